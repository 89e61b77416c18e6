import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)


@pytest.hookimpl(tryfirst=True)  # before xdist's, which turns "no" into "load"
def pytest_cmdline_main(config):
    """``-n N`` without ``--dist`` sends whole files to a worker (``--dist loadfile``).

    A file's tests share compiled programs and module fixtures (test_discrepancy's flights,
    test_nested_round's traced programs); the default ``load`` splits files in chunks over the
    workers, which then both compile them. Measured on core 1 with 2 workers over
    test_discrepancy.py + test_nested_round.py: 406 s of work with ``load``, 382 s with
    ``loadfile``; per-test serial durations give both schedules the same balance (about
    850 s per worker). An explicit ``--dist`` is kept.
    """
    option = config.option
    if getattr(option, "numprocesses", None) and getattr(option, "dist", "no") == "no":
        option.dist = "loadfile"
