"""``python -m mavdob``: the same as the ``mavdob`` console command."""

from mavdob.commands.cli import main

raise SystemExit(main())
