"""The studies' progress bars: a :class:`ProgressLog` asks for them and prints its lines above
them on stderr; a plain log (tests, the Python API) gets none; the commands take --no-progress."""
from __future__ import annotations

import argparse

from studies.progress import ProgressLog, _NoBar, phase_bar


def test_bars_only_for_a_progress_log(capsys):
    assert isinstance(phase_bar(print, 5, "x"), _NoBar) and isinstance(phase_bar(None, 5, "x"), _NoBar)
    assert isinstance(phase_bar(ProgressLog(), 0, "x"), _NoBar)  # nothing to count
    bar = phase_bar(ProgressLog(), 3, "training runs")
    ProgressLog()("[study] a line")
    bar.update(3)
    bar.close()
    err = capsys.readouterr().err
    assert "[study] a line" in err and "training runs" in err and "3/3" in err


def test_commands_take_no_progress():
    from studies import audit, transfer
    from studies.fit import command as fit
    from training.priors import command as prior

    for mod, argv in ((audit, ["--config", "c.yaml"]), (transfer, ["--config", "c.yaml"]),
                      (fit, ["t", "--scene", "s.yaml", "--out", "o"]), (prior, ["--data", "d", "--out", "p.npz"])):
        p = argparse.ArgumentParser()
        mod.add_arguments(p)
        assert p.parse_args(argv).no_progress is False and p.parse_args([*argv, "--no-progress"]).no_progress
