# A Dask scheduler, N single-threaded workers and a shared volume for the study store.
#
#   docker compose up -d --scale worker=4          # scheduler + 4 workers, dashboard on :8787
#   docker compose run --rm sweep                  # the default sweep into /data/default.zarr
#   docker compose run --rm sweep python -m sweeps.run /specs/my_study.toml \
#       --scheduler tcp://scheduler:8786 --store /data/my_study.zarr
#   docker compose down                            # the store stays in the `store` volume
#
# The same topology is tested without Docker in tests/sweeps/test_sweep_service.py
# (test_scheduler_and_workers_as_separate_processes).
x-granjam: &granjam
  image: granjam:latest
  build:
    context: .
    dockerfile: cluster/Dockerfile
  environment:
    NUMBA_NUM_THREADS: "1"
    OMP_NUM_THREADS: "1"
    # a run is retried on another worker this many times when its worker dies
    DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES: "5"
  volumes:
    - store:/data
    - ./specs:/specs:ro

services:
  scheduler:
    <<: *granjam
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "8786:8786"
      - "8787:8787"

  worker:
    <<: *granjam
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1", "--memory-limit", "4GiB"]
    depends_on: [scheduler]
    deploy:
      replicas: 2
    restart: unless-stopped

  sweep:
    <<: *granjam
    command: ["python", "-m", "sweeps.run", "--scheduler", "tcp://scheduler:8786", "--workers", "2", "--store", "/data/default.zarr"]
    depends_on: [scheduler, worker]
    profiles: ["sweep"]

volumes:
  store:
