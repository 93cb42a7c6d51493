"""Where studies run (:mod:`~periodic_ocp.cluster.engine`: in process, a local Dask cluster or a
running one) and what they leave (:mod:`~periodic_ocp.cluster.store`: a study's directory)."""
