"""The console commands: ``mavdob`` (``cli``) and one module per subcommand.

Each command module defines ``HELP``, ``add_arguments(parser)`` and ``run(args)``, and imports
what it needs inside ``run`` or ``add_arguments`` so that ``mavdob --help`` loads almost nothing.
On top of everything: nothing else imports this package.
"""
