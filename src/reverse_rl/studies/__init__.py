"""Studies: lists of jobs (:mod:`~reverse_rl.studies.job`), one executor
(:mod:`~reverse_rl.studies.execute`), one store (:mod:`~reverse_rl.studies.store`), and
one module per study (:mod:`~reverse_rl.studies.table1`,
:mod:`~reverse_rl.studies.irreversible`, :mod:`~reverse_rl.studies.scaling`,
:mod:`~reverse_rl.studies.sweep`), run by :func:`~reverse_rl.studies.study.run_study`."""
