"""Learning on the envs: SB3 training recipes (:mod:`~quadnmpc.learn.train`), behaviour cloning
and DAgger from the NMPC expert (:mod:`~quadnmpc.learn.imitate`), Minari datasets of expert
flights (:mod:`~quadnmpc.learn.data`) and the leaderboard that flies learned policies next to
the NMPC (:mod:`~quadnmpc.learn.leaderboard`). Needs the ``rl`` extra (and ``data`` for
Minari); the submodules import their heavy dependencies when used.
"""
