import pytest

from pimd.train.plot import main

LOG = "iteration,wall_s,samples,mean_reward,mean_episode_length,estimator_vel_loss,terrain_level\n"


def test_bad_logs_are_one_line_errors(tmp_path, capsys):
    assert main([str(tmp_path / "missing.csv")]) == 2
    assert "missing.csv: log not found" in capsys.readouterr().err
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    assert main([str(other)]) == 2
    assert "other.csv: not a pimd-train log" in capsys.readouterr().err
    old = tmp_path / "old.csv"  # a log from before the cpu_s column
    old.write_text(LOG + "1,1.0,100,0.1,1,0.01,0\n")
    assert main([str(old), "--x", "cpu_s"]) == 2
    assert "old.csv: no 'cpu_s' column to plot against" in capsys.readouterr().err


def test_two_runs_against_wall_time(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    logs = []
    for name, rate in (("a", 1.0), ("b", 2.0)):
        (tmp_path / name).mkdir()
        log = tmp_path / name / "log.csv"
        log.write_text(LOG + "".join(f"{i},{i * rate},{i * 100},{i * 0.1},{i},0.01,0\n" for i in range(1, 6)))
        logs.append(str(log))
    out = tmp_path / "both.png"
    assert main([*logs, "--x", "wall_s", "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    assert "wrote" in capsys.readouterr().out
