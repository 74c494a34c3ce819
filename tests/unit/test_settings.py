"""The pool's defaults (service/settings.py): a worker per core, each free to spread a lone frame over the
cores, so that raising the worker count never slows a single request down (the earlier rule split the cores
between the workers: with 2 workers on 2 cores a lone 512² frame took ~120 ms instead of ~90)."""

from __future__ import annotations

import pytest

from service import settings as settings_module
from service.settings import MAX_DEFAULT_LP_THREADS, MAX_DEFAULT_WORKERS, Settings


@pytest.fixture
def cores(monkeypatch: pytest.MonkeyPatch):
    def set_cores(n: int) -> None:
        monkeypatch.setattr(settings_module, "available_cpus", lambda: n)

    for key in ("SSAO_WORKERS", "SSAO_LP_NUM_THREADS"):
        monkeypatch.delenv(key, raising=False)
    return set_cores


@pytest.mark.parametrize(("n", "workers", "threads"), [(1, 1, 1), (2, 2, 2), (6, 6, 4), (32, 8, 4)])
def test_a_worker_per_core_each_with_every_core(cores, n: int, workers: int, threads: int) -> None:
    cores(n)
    s = Settings(_env_file=None)
    assert (s.workers, s.llvmpipe_threads()) == (workers, threads)
    assert workers == min(n, MAX_DEFAULT_WORKERS) and threads == min(n, MAX_DEFAULT_LP_THREADS)


def test_more_workers_do_not_take_threads_from_a_lone_frame(cores) -> None:
    cores(2)
    assert {Settings(_env_file=None, workers=w).llvmpipe_threads() for w in (1, 2, 4)} == {2}


def test_explicit_thread_count_wins(cores, monkeypatch: pytest.MonkeyPatch) -> None:
    cores(16)
    assert Settings(_env_file=None, lp_num_threads=1).llvmpipe_threads() == 1
    monkeypatch.setenv("SSAO_LP_NUM_THREADS", "3")
    monkeypatch.setenv("SSAO_WORKERS", "5")
    s = Settings(_env_file=None)
    assert (s.workers, s.llvmpipe_threads()) == (5, 3)


def test_numba_caches_in_the_temp_folder_only_where_it_has_no_place_of_its_own(tmp_path) -> None:
    """service/__init__.py: NUMBA_CACHE_DIR is set only where neither the package's folder nor the user's
    cache folder can be written (a read-only root filesystem), and then to a folder in the temp folder."""
    from service import NUMBA_FALLBACK, numba_cache_dir

    package, user, temp = tmp_path / "pkg", tmp_path / "home" / ".cache" / "numba", tmp_path / "tmp"
    for writable, expected in (
        ({package, user}, None),
        ({package}, None),
        ({user}, None),
        (set(), str(temp / NUMBA_FALLBACK)),
    ):
        assert numba_cache_dir(package, user, temp, writable=lambda p, w=writable: p in w) == expected
    # the real test of writability: a folder yet to be made is writable where its nearest existing one is
    (tmp_path / "home").mkdir()
    assert numba_cache_dir(package, user, temp) is None
    (tmp_path / "file").write_text("")
    assert numba_cache_dir(tmp_path / "file" / "pkg", tmp_path / "file" / "c", temp) == str(temp / NUMBA_FALLBACK)
