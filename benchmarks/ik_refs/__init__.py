"""IK references for ``bench_ik_vs_pink.py``: each solver in its own worker process.

Layout:
    * :mod:`.protocol`: the problem description and the typed messages between the benchmark
      and a worker (msgpack, length-prefixed, lock-step), one codec; stdlib + numpy + msgpack
      only, since every reference's venv imports it.
    * :mod:`.worker`: the worker side: the :class:`~.worker.IkSolver` interface and the loop
      that answers ``reset`` / ``step`` / ``block`` and times each solver step.
    * ``ours_worker``, ``pink_worker`` (the project's venv), ``placo_worker``, ``mink_worker``
      (each in its own venv, :mod:`.venvs`): one solver each, configured from the problem.
    * :mod:`.problem` (benchmark side): the problem built from the loaded robot.
    * :mod:`.client` (benchmark side): starts a worker and talks to it.
    * :mod:`.scorer` (benchmark side): one pinocchio + coal checker for every trajectory.
    * :mod:`.compare` (benchmark side): the interleaved runs and the table.

Nothing here imports at package level, so a worker in a foreign venv pulls in only what it uses.
"""
