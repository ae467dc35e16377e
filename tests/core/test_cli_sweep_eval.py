"""pimd-eval's flags in the CLI sweep: a bad one is one line naming it, exit 2, before any trial."""
import pytest

from cli_refusal import refused
from pimd.eval_cli import JOBS_PER_CPU, cpu_count, main
from pimd.robot_config import configs_dir

GR1_POLICY = str(configs_dir() / "policies" / "gr1_stand.onnx")


@pytest.mark.parametrize("argv, says", [
    (["--trials", "0"], "pimd-eval: --trials 0: needs an integer from 1 to 10000"),
    (["--trials", "1e9"], "pimd-eval: argument --trials: invalid int value: '1e9'"),
    (["--jobs", "0"], "pimd-eval: --jobs 0: needs an integer from 1 to"),
    (["--jobs", "100000"], f"pimd-eval: --jobs 100000: needs an integer from 1 to {JOBS_PER_CPU * cpu_count()}"),
    (["--push", "-1"], "pimd-eval: --push -1: needs a number from 0 to 100000"),
    (["--push", "nan"], "pimd-eval: --push nan: needs a number from 0"),
    (["--time", "0"], "pimd-eval: --time 0: needs a number above 0 up to 3600"),
    (["--time", "inf"], "pimd-eval: --time inf: needs a number above 0"),
    (["--goal-m", "0.05"], "pimd-eval: --goal-m 0.05: needs a number above 0.1 up to 100"),
    (["--seed=-1"], "pimd-eval: --seed -1: needs an integer from 0 to 2**63 - 1"),
    (["--terrain", "lava"], "pimd-eval: unknown terrain 'lava' (known: flat, stairs_up"),
    (["--terrain", "flat", "--terrain", "flat"], "pimd-eval: --terrain flat: given twice"),
    (["--vx", "5"], "pimd-eval: --vx: 5 is outside [-0.5, 1]"),
    (["--wz", "nan"], "pimd-eval: --wz: nan is outside [-1, 1]"),
    (["--policy", "missing.onnx"], "pimd-eval: missing.onnx: policy file not found"),
    (["--policy", GR1_POLICY], f"pimd-eval: {GR1_POLICY}: policy is for robot 'gr1', config is 'h1'"),
    (["--policy", ""], "pimd-eval: argument --policy: empty value ''"),
    (["--terrain", " "], "pimd-eval: argument --terrain: empty value ' '"),
    (["--tri", "3"], "pimd-eval: unrecognized arguments: --tri 3"),  # no abbreviations
    (["--heights", "lidar"], "pimd-eval: argument --heights: invalid choice: 'lidar'"),
])
def test_bad_flags_are_one_line_exit_2(argv, says, capsys):
    err = refused(capsys, main, ["--robot", "h1", *argv])
    assert err.startswith(says), err


def test_a_bad_robot_is_one_line(capsys):
    assert refused(capsys, main, ["--robot", "nope"]).startswith("pimd-eval: unknown robot 'nope'")
    err = refused(capsys, main, ["--trials", "2"])
    assert err.startswith("pimd-eval: the following arguments are required: --robot"), err
