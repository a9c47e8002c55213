"""Recording and replay of whole sessions in MCAP (issue 12).

Modules, one job each:
    * :mod:`.config`: typed configs of ``record`` and ``replay`` (``record.toml``, ``replay.toml``).
    * :mod:`.schemas`: MCAP schema of each message type (JSON Schema from the dataclasses).
    * :mod:`.gaps`: per-publisher-run sequence accounting (what was lost on the way).
    * :mod:`.session_file`: one MCAP file: channels, attachments, metadata, timed chunks.
    * :mod:`.writer`: the bounded queue and the writer thread, with rotation.
    * :mod:`.foxglove`: JSON channels that Foxglove shows without plugins.
    * :mod:`.reader`: reading a recording, also one a killed recorder left.
    * :mod:`.record`: ``astro-teleop record``, the Zenoh side.
    * :mod:`.hardware_guard`: may replayed commands reach this network's bridge?
    * :mod:`.replay`: ``astro-teleop replay``.
    * :mod:`.rerun`: ``astro-teleop rerun``: the IK offline, on recorded time.
    * :mod:`.export`: ``astro-teleop export``: episodes for learning (npz).

The file layout and every choice are in ``docs/recording.md``.
"""
