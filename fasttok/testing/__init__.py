"""Fixtures for tests and benchmarks: synthetic actions and robot-log writers.

* :mod:`fasttok.testing.data`: the one generator of synthetic action data
  (random-walk and sine chunks and episodes), seeded by a numpy ``Generator``.
* :mod:`fasttok.testing.rosbag_writer`: ROS1 ``.bag`` and rosbag2 writers
  (records are :class:`~fasttok.testing.rosbag_writer.LogMessage`).
* :mod:`fasttok.testing.mcap_writer`: MCAP writers (ROS2 CDR, JSON, protobuf).
* :mod:`fasttok.testing.rss`: peak RSS summed over a process tree (workers included), for benchmarks:
  :func:`~fasttok.testing.rss.run_measured`, :class:`~fasttok.testing.rss.PeakRSS`, ``python -m fasttok.testing.rss -- CMD``.
* :mod:`fasttok.testing.lerobot_v21`: the LeRobot v2.1 layout, for the v2.1 reader's tests
  (it writes through :func:`fasttok.artifacts.atomic_directory`, like the product writers).

The log writers make fixtures, not products (``fasttok convert`` writes
LeRobot and ``.npz`` through :mod:`fasttok.writers`). They never replace a
path they find: the target must be absent (or, for a rosbag2 directory, an
empty folder), and the file or folder appears whole, by a rename, or not at all.
Importing this package loads no format library; each writer imports
rosbags/mcap when it runs.
"""
