"""Captures: tlog writing, robust reading, replay of our own captures, analysis of an autopilot's.

``tlog`` (the writer) imports nothing of ours, so that both processes' links can record with it.

May import: the shared vocabulary, ``mavdob.control`` and ``mavdob.link``.  Never ``studies`` or
``commands``.
"""
