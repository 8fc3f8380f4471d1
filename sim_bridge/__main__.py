"""``python -m sim_bridge``: the same as the ``mavdob-sim`` console command."""

from sim_bridge.cli import main

raise SystemExit(main())
