"""Dependencies point one way: the controller core never imports the simulator or MAVLink."""

import subprocess
import sys

CORE_MODULES = ["mavdob.core", "mavdob.filters", "mavdob.observers", "mavdob.controller", "mavdob.mixer"]


def test_controller_core_imports_neither_simulator_nor_mavlink():
    code = (
        "import sys\n"
        + "".join(f"import {m}\n" for m in CORE_MODULES)
        + "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('sim_bridge', 'pymavlink'))\n"
        + "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
