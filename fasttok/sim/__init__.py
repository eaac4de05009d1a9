"""The ``sim`` extra: Meta-World evaluation under real-time execution (MuJoCo, metaworld).

Install with ``pip install 'fasttok[sim]'``. Nothing heavy is imported here;
:mod:`fasttok.sim.env` and :mod:`fasttok.sim.experts` import metaworld when an
environment or expert is built.

* :mod:`~fasttok.sim.env`: tasks, seeded layouts, the no-op, state copies.
* :mod:`~fasttok.sim.experts`: scripted experts as actions and chunk planners.
* :mod:`~fasttok.sim.planners`: the ``Planner`` interface (expert, policy).
* :mod:`~fasttok.sim.protocols`: sync, realfast, naive-async, restricted on a simulated clock.
* :mod:`~fasttok.sim.metrics`: success rates with intervals, progress, pauses, latency.
* :mod:`~fasttok.sim.record`: scripted demonstrations as a LeRobot dataset.
* :mod:`~fasttok.sim.evaluate`: tasks × episodes → a typed report.
* :mod:`~fasttok.sim.video`: MP4s with the queue drawn on the frames.
"""
