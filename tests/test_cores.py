"""The busy-cores warning: when it fires and what it says."""
import logging

import pytest

from lift_dl.cores import available_cores, busy_cores_warning


@pytest.mark.parametrize("threads,load,cores", [(1, 9.0, 2), (2, 0.8, 2), (2, 1.0, 2), (4, 3.9, 8)])
def test_no_warning_when_the_cores_are_free_or_one_thread(threads, load, cores):
    assert busy_cores_warning(threads, load=load, cores=cores) is None


@pytest.mark.parametrize("threads,load,cores", [(2, 1.2, 2), (2, 9.0, 2), (8, 2.0, 8)])
def test_warning_names_threads_load_and_cores(threads, load, cores):
    msg = busy_cores_warning(threads, load=load, cores=cores)
    assert msg is not None
    assert f"{threads} threads" in msg and f"{load:.1f}" in msg and f"{cores} cores" in msg


def test_available_cores_is_positive():
    assert available_cores() >= 1


def test_training_warns_on_busy_cores(tmp_path, monkeypatch, caplog):
    """train.run logs the warning before training when the load leaves too few cores."""
    import lift_dl.train.loop as loop
    from hydra import compose, initialize_config_dir
    from pathlib import Path

    monkeypatch.setattr(loop, "busy_cores_warning", lambda threads: f"fake busy, {threads} threads")
    monkeypatch.setattr(loop, "_run", lambda cfg, ctx: {})
    configs = Path(__file__).resolve().parents[1] / "configs"
    with initialize_config_dir(config_dir=str(configs), version_base=None):
        cfg = compose("train", overrides=[f"run_dir={tmp_path}", "device=cpu", "threads=2"])
    with caplog.at_level(logging.WARNING, logger=loop.log.name):
        loop.run(cfg)
    assert "fake busy, 2 threads" in caplog.text


def _env_after(code: str, env: dict) -> str:
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         env={**env, "PYTHONPATH": str(root)}, check=True)
    return out.stdout.strip()


def test_passive_omp_is_set_before_the_threaded_libraries_load_and_not_over_a_users_value():
    """``lift depth`` sets OMP_WAIT_POLICY=PASSIVE before torch loads; a value the user set stays,
    and once torch is loaded (too late to matter) it is left alone."""
    import os
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    show = "import os; print(r, os.environ.get('OMP_WAIT_POLICY'))"
    assert _env_after(f"from lift_dl.cores import passive_omp; r = passive_omp(); {show}", env) == "True PASSIVE"
    assert _env_after(f"from lift_dl.cores import passive_omp; r = passive_omp(); {show}",
                      {**env, "OMP_WAIT_POLICY": "ACTIVE"}) == "False ACTIVE"
    assert _env_after(f"import torch; from lift_dl.cores import passive_omp; r = passive_omp(); {show}",
                      env) == "False None"
    code = ("import os, sys\nfrom lift_dl.cli import main\nr = main(['depth', '--input', 'missing.h5', '--output', "
            "'x.h5']) == 2\nprint(r, os.environ.get('OMP_WAIT_POLICY'))")
    assert _env_after(code, env) == "True PASSIVE"
