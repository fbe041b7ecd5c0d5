"""Shared settings and scenes of the speed suite (see benchmarks/README.md).

Every benchmark runs on one core (the thread counts are set here, before numba or numpy start
their pools) on the standard scenes of ``granjam.bench`` at a small N, and records its figure
(particle-steps/s, or what it measures) with the ``figures`` fixture: in the benchmark's ``extra_info``
(saved by ``--benchmark-save``) and in a table printed at the end of the session.
"""

from __future__ import annotations

import importlib.util
import os

for _var in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402

if importlib.util.find_spec("pytest_benchmark") is None:
    # the suite needs the `bench` extra; without it the directory collects nothing
    collect_ignore_glob = ["test_*.py"]

#: (benchmark name, figure name, value, unit) of every figure recorded in this session
FIGURES: list[tuple[str, str, float, str]] = []


def pytest_addoption(parser):
    group = parser.getgroup("granjam benchmarks")
    group.addoption("--bench-n", type=int, default=2000,
                    help="particles per scene (default 2000; the d015-x04 scene needs > 1300 for the minimum image)")
    group.addoption("--bench-steps", type=int, default=1000, help="engine steps per timed round (default 1000)")


@pytest.fixture(scope="session")
def bench_n(request) -> int:
    """Particles per scene (``--bench-n``)."""
    return request.config.getoption("--bench-n")


@pytest.fixture(scope="session")
def bench_steps(request) -> int:
    """Engine steps per timed round (``--bench-steps``)."""
    return request.config.getoption("--bench-steps")


@pytest.fixture(scope="session")
def scene_configs(bench_n):
    """A cache of relaxed scene configurations, ``scene_configs(name)`` -> dict (granjam.bench npz layout).

    Built with ``granjam.bench.make_scene`` (seed 0) the first time a scene is asked for, with a
    shorter relaxation than ``python -m granjam.bench`` so that the suite stays short.
    """
    from granjam.bench import SCENES, make_scene

    cache: dict[str, dict] = {}

    def get(name: str) -> dict:
        if name not in cache:
            try:
                cache[name] = make_scene(SCENES[name], bench_n, seed=0, relax_steps=4000)
            except ValueError as err:  # a box too small for the minimum image at this N
                pytest.skip(f"{name} at N = {bench_n}: {err}")
        return cache[name]

    return get


class Figures:
    """The figures of one benchmark: ``figures("particle_steps_per_s", value, "1/s")``.

    Each is put in the benchmark's ``extra_info`` (saved by ``--benchmark-save``) and in the
    table printed at the end of the session.
    """

    def __init__(self, benchmark):
        self.benchmark = benchmark

    def median_s(self) -> float | None:
        """Median seconds of the benchmark's rounds (None when benchmarks are disabled)."""
        stats = getattr(self.benchmark, "stats", None)
        return None if stats is None else float(stats.stats.median)

    def __call__(self, name: str, value: float, unit: str) -> None:
        """Record one figure.

        Parameters
        ----------
        name : str
            Key in ``extra_info`` (e.g. ``"particle_steps_per_s"``).
        value : float
            The figure.
        unit : str
            Its unit, for the printed table.
        """
        self.benchmark.extra_info[name] = value
        FIGURES.append((self.benchmark.name, name, value, unit))

    def per_second(self, name: str, count: float, unit: str) -> None:
        """Record ``count`` / median round seconds (nothing when benchmarks are disabled)."""
        median = self.median_s()
        if median:
            self(name, count / median, unit)


@pytest.fixture
def figures(benchmark) -> Figures:
    """The :class:`Figures` of this test's benchmark."""
    return Figures(benchmark)


def pytest_terminal_summary(terminalreporter):
    if not FIGURES:
        return
    terminalreporter.section("granjam figures (median round)")
    width = max(len(b) for b, *_ in FIGURES)
    for bench, name, value, unit in FIGURES:
        terminalreporter.write_line(f"{bench:<{width}}  {name:<28} {value:12.4g} {unit}")
