"""Deployment of the sweep service.

- LocalCluster defaults (one single-threaded worker process per core, Numba threads
  pinned to 1): sweeps.dask_cluster.make_local_cluster / sweeps.dask_cluster.WORKER_ENV
- cluster/Dockerfile: the image for scheduler, workers and coordinator; the root
  docker-compose.yml runs a scheduler, N workers and a shared store volume
- cluster/slurm.py: the same sweep on SLURM through dask-jobqueue
- cluster/warmup.py: fill the Numba cache (image build, job start-up)
"""
