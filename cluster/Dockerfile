# Worker (and coordinator) image of the granjam sweep service.
#   docker build -f cluster/Dockerfile -t granjam:latest .
# The same image runs `dask scheduler`, `dask worker` and `python -m sweeps.run`.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    NUMBA_NUM_THREADS=1 \
    OMP_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    NUMBA_CACHE_DIR=/opt/numba-cache

WORKDIR /opt/granjam
COPY pyproject.toml README.md ./
COPY granjam ./granjam
COPY sweeps ./sweeps
COPY cluster ./cluster
RUN pip install . \
 && mkdir -p "$NUMBA_CACHE_DIR" \
 && python -m cluster.warmup \
 && chmod -R a+rwX "$NUMBA_CACHE_DIR"

# the study store lives on a shared volume mounted here
VOLUME ["/data"]
WORKDIR /data
EXPOSE 8786 8787
CMD ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1"]
