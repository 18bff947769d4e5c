"""Recording and replaying runs: MCAP files with JSON messages and Foxglove schemas.

* :mod:`hil.log.mcap_log` - the recorder (crash-safe ``.partial``, periodic flushes) and
  the typed reader;
* :mod:`hil.log.records` - reading any recording in file order, up to its damage;
* :mod:`hil.log.replay_link` - a log as a vehicle (``ReplayLink``);
* :mod:`hil.log.compare` - two logs channel by channel, the first divergence;
* :mod:`hil.log.foxglove_views` - frames, sonar point clouds and tracks for Foxglove.
"""
