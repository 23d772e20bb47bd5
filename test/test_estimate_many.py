"""``msg_tools estimate`` over many bags: a folder of bags and single bags into an output folder,
in parallel worker processes; one bad bag is reported and the others finish; the exit status says
whether all succeeded. The single ``IN_BAG OUT_BAG`` form is unchanged.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from kinematic_estimator.core.config import default_values, estimator_config
from kinematic_estimator.offline.many import bags_in, output_paths
from kinematic_estimator.offline.synth import Scenario, write_bag
from msg_tools.bag import BagReader
from msg_tools.cli import main
from msg_tools.errors import BagError, BagNotFoundError

CONFIG = estimator_config(default_values())


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder of three bags, one of them damaged in its middle, and a stray file."""
    root = tmp_path_factory.mktemp("many") / "recordings"
    for i in range(3):
        write_bag(root / f"run{i + 1}", Scenario(duration_s=1.0, rate_hz=500.0, noise_rad=1e-3, seed=i), CONFIG)
    damaged = root / "run3" / "run3_0.mcap"
    data = bytearray(damaged.read_bytes())
    data[len(data) // 2] ^= 0xFF
    damaged.write_bytes(bytes(data))
    (root / "notes.txt").write_text("not a bag")
    return root


def _messages(bag: Path) -> list[tuple[str, int, bytes]]:
    with BagReader(bag) as reader:
        return [(m.topic, m.log_time_ns, m.data) for m in reader.messages()]


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_a_folder_of_bags_in_parallel_one_bad_bag_reported(
    bags: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], jobs: str
) -> None:
    out = tmp_path / "estimates"
    assert main(["estimate", str(bags), str(out), "--jobs", jobs]) == 1  # one bag failed
    captured = capsys.readouterr()
    assert "run3" in captured.err and "error" in captured.err and "Traceback" not in captured.err
    assert "2 of 3 bags estimated" in captured.out
    for name in ("run1", "run2"):
        single = tmp_path / f"single_{name}"
        assert main(["estimate", str(bags / name), str(single)]) == 0
        assert _messages(out / name) == _messages(single)  # the same as one at a time


def test_bags_and_an_output_folder_given_with_o(bags: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o"
    assert main(["estimate", str(bags / "run1"), str(bags / "run2"), "-o", str(out), "--offline"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["run1", "run2"]
    text = capsys.readouterr().out
    assert "offline (RTS smoother): 2 of 2 bags estimated" in text and "run1 -> " in text
    assert main(["estimate", str(bags / "run1"), str(bags / "run2"), "-o", str(out)]) == 1  # outputs exist
    assert "already exists" in capsys.readouterr().err
    assert main(["estimate", str(bags / "run1"), str(bags / "run2"), "-o", str(out), "--overwrite"]) == 0


def test_the_single_form_is_unchanged(bags: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["estimate", str(bags / "run1"), str(tmp_path / "one")]) == 0
    assert capsys.readouterr().out.startswith("online (causal filter): 1000 tactile messages -> 500 estimates")
    assert main(["estimate", str(bags / "run1")]) == 1
    assert "needs an output" in capsys.readouterr().err


def test_inputs_and_outputs_are_checked_before_anything_runs(bags: Path, tmp_path: Path) -> None:
    assert [p.name for p in bags_in([bags])] == ["run1", "run2", "run3"]
    with pytest.raises(BagNotFoundError, match="neither a bag nor a folder"):
        bags_in([tmp_path])
    with pytest.raises(BagNotFoundError, match="no such"):
        bags_in([tmp_path / "missing"])
    twin = tmp_path / "elsewhere" / "run1"
    shutil.copytree(bags / "run1", twin)
    with pytest.raises(BagError, match="both be written"):
        output_paths([bags / "run1", twin], tmp_path / "out")
    with pytest.raises(BagError, match="would replace it"):
        output_paths([bags / "run1"], bags)
