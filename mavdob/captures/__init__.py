"""Captures: tlog writing and robust reading, replay of our own link, analysis of an autopilot's log, playback.

``tlog`` (the writer) imports nothing of ours, so that both processes' links can record with it.
``reader`` and ``clocks`` read a tlog and place its time stamps; ``replay`` feeds our own link's
recorded sensor messages to a fresh ControllerNode; ``playback`` plays a capture into a live link;
``telemetry`` and ``ulog`` turn an autopilot's tlog or PX4 ULog into one vehicle's signals, which
``vehicle``, ``flights``, ``thrust``, ``spectra`` and ``analysis`` identify, segment and analyse.

May import: the shared vocabulary, ``mavdob.control`` and ``mavdob.link``.  Never ``studies`` or
``commands``.
"""
