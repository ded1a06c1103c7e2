"""The transfer-matrix CLI on a tiny config: outputs, checkpoint reuse, bad input refused
before any work; the tables and figures written from a result."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import transfer_matrix
from experiments.transfer_matrix import noise_from_cli, write_outputs
from qjax.agents import TrainConfig
from qjax.quantum.noise import NoiseProfile
from qjax.transfer import AgentBatch, run_transfer

# one f_train (one training compilation), two f_inf, two shot counts
TINY = ["--seeds", "2", "--episodes", "2", "--episode-seconds", "1", "--train-frequencies",
        "50", "--inference-frequencies", "25", "50", "--shots", "128", "1024",
        "--eval-episodes", "2", "--mitigate", "--no-progress"]


@pytest.fixture(scope="module")
def tiny_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "tm"
    assert transfer_matrix.main(TINY + ["--out", str(out)]) == 0
    return out


def test_outputs(tiny_out, capsys):
    d = tiny_out / "paper" / "fake_adonis_QB3"
    for mode in ("unmitigated", "mitigated", "difference"):
        assert (d / f"heatmaps_{mode}.png").stat().st_size > 1000
        for n in (128, 1024):
            assert (d / f"heatmap_{mode}_{n}shots.png").stat().st_size > 1000
            table = (d / f"table_{mode}_{n}shots.csv").read_text().splitlines()
            assert table[0].endswith(",25,50") and len(table) == 2  # header + f_train 50
    res = json.loads((d / "transfer.json").read_text())
    assert res["recipe"] == "paper" and res["seeds"] == [0, 1]
    assert res["train_config"]["shots"] == 4096 and res["train_config"]["actor_lr"] == 0.05
    assert res["noise"]["preset"] == "fake_adonis" and res["noise"]["t2_ns"] == 23000.0
    m = res["matrices"]["unmitigated"]["128"]
    assert len(m["mean"]) == 1 and len(m["mean"][0]) == 2
    assert all(0 < v <= 1.0 for row in m["mean"] for v in row)  # 1 s episodes
    assert all(n == 4 for row in m["n"] for n in row)  # 2 seeds x 2 episodes
    training = json.loads((d / "training.json").read_text())
    assert set(training["summary"]) == {"50"}
    assert len(training["returns"]["50"]) == 2 and len(training["returns"]["50"][0]) == 2
    assert (d / "training_curves.png").stat().st_size > 1000
    assert (tiny_out / "paper" / "train" / "f50Hz" / "agents" / "seed_1" / "meta.json").exists()


def test_rerun_loads_checkpoints_and_reproduces(tiny_out, capsys):
    d = tiny_out / "paper" / "fake_adonis_QB3"
    before = json.loads((d / "transfer.json").read_text())["matrices"]
    capsys.readouterr()
    assert transfer_matrix.main(TINY + ["--out", str(tiny_out)]) == 0
    text = capsys.readouterr().out
    assert text.count("(loaded from checkpoints)") == 1
    assert "training 2 agents" not in text
    assert json.loads((d / "transfer.json").read_text())["matrices"] == before
    assert "readout mitigation, 1024 shots" in text


def test_changed_recipe_in_same_out_is_refused(tiny_out, capsys):
    argv = [a if a != "2" else "3" for a in TINY]  # --episodes 3 (and seeds 3, eval 3)
    assert transfer_matrix.main(argv + ["--out", str(tiny_out)]) == 2
    assert "different run" in capsys.readouterr().err


@pytest.mark.parametrize("argv, match", [
    (["--frequencies", "0"], "20, 25, 33, 50, 100"),
    (["--frequencies", "50", "fast"], "20, 25, 33, 50, 100"),
    (["--inference-frequencies", "-5"], "20, 25, 33, 50, 100"),
    (["--shots", "0"], "128, 256, 512, 1024"),
    (["--shots", "12.5"], "128, 256, 512, 1024"),
    (["--noise", "ibm_kyiv"], "fake_adonis, vtt_q5, noiseless"),
    (["--qubit", "QB9"], "QB1, QB2, QB3, QB4, QB5"),
    (["--noise", "vtt_q5", "--qubit", "QB1"], "only to fake_adonis"),
    (["--ansatz", "hsiao", "--noise", "vtt_q5"], "fake_adonis only"),
    (["--ansatz", "skolik:2", "--qubit", "QB1"], "applies to the paper's circuit only"),
])
def test_bad_input_refused_before_work(argv, match, tmp_path, capsys):
    assert transfer_matrix.main(argv + ["--out", str(tmp_path / "x")]) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("argv", [["--seeds", "0"], ["--eval-episodes", "0"],
                                  ["--recipe", "fast"], ["--episodes", "-1"],
                                  ["--episode-seconds", "0"], ["--ansatz", "nope"],
                                  ["--ansatz", "reupload:2"]])
def test_bad_flags_are_argparse_errors(argv, capsys):
    with pytest.raises(SystemExit) as e:
        transfer_matrix.parse_args(argv)
    assert e.value.code == 2


@pytest.fixture(scope="module")
def result():
    """A mitigated run of four fixed (untrained) actors at two f_inf and two shot counts."""
    cfg = TrainConfig(model="hybrid_ps", frequency_hz=50.0, episodes=10, shots=64,
                      solve_window=10)
    actor, _ = cfg.make_models()
    params = [actor.init(jax.random.key(s), jnp.zeros(4), jax.random.key(0)) for s in range(4)]
    agents = AgentBatch(actor=actor, actor_params=jax.tree.map(lambda *x: jnp.stack(x), *params),
                        train_frequency_hz=np.array([25.0, 25.0, 50.0, 50.0]),
                        seeds=np.array([0, 1, 0, 1]), solved_episode=np.full(4, -1))
    return run_transfer(jax.random.key(0), agents, inference_frequencies_hz=[25, 50],
                        shots=[128, 1024], episodes=2, noise=NoiseProfile.fake_adonis("QB3"),
                        mitigate=True, episode_seconds=1.0,
                        noise_info={"preset": "fake_adonis", "qubit": "QB3"}, progress=False)


def test_write_outputs(result, tmp_path):
    res = result
    files = write_outputs(res, tmp_path, extra={"recipe": "test"})
    names = {p.name for ps in files.values() for p in ps}
    for mode in ("unmitigated", "mitigated", "difference"):
        assert f"heatmaps_{mode}.png" in names
        for n in (128, 1024):
            assert f"heatmap_{mode}_{n}shots.png" in names
            assert f"table_{mode}_{n}shots.csv" in names
    for p in files["png"]:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (tmp_path / "table_unmitigated_1024shots.csv").read_text().splitlines()
    assert table[0].split(",")[1:] == ["25", "50"]
    c = res.cells(False)
    assert table[2].split(",")[2] == f"{c['mean'][1, 1, 1]:.2f} ± {c['std'][1, 1, 1]:.2f}"
    data = json.loads((tmp_path / "transfer.json").read_text())
    assert data["recipe"] == "test" and data["noise"]["qubit"] == "QB3"
    assert data["noise"]["t1_ns"] == 25000.0
    npz = np.load(tmp_path / "durations.npz")
    np.testing.assert_array_equal(npz["durations_s"], res.durations_s)
    np.testing.assert_array_equal(npz["seeds"], res.seeds)
    long = (tmp_path / "durations.csv").read_text().splitlines()
    assert len(long) == 1 + 2 * 2 * 2 * 2  # header + modes x shots x f_train x f_inf
    diff = (tmp_path / "table_difference_128shots.csv").read_text().splitlines()
    dc = res.difference_cells()
    assert diff[1].split(",")[1] == f"{dc['mean'][0, 0, 0]:.2f} ± {dc['std'][0, 0, 0]:.2f}"


def test_bad_noise_and_qubit():
    with pytest.raises(ValueError, match="fake_adonis, vtt_q5, noiseless"):
        noise_from_cli("ibm_kyiv", None)
    with pytest.raises(ValueError, match="QB1, QB2, QB3, QB4, QB5"):
        noise_from_cli("fake_adonis", "QB7")
    assert noise_from_cli("fake_adonis", None)[1] == {"preset": "fake_adonis", "qubit": "QB3"}


def test_exact_training_backend(tmp_path, capsys):
    argv = ["--seeds", "1", "--episodes", "2", "--episode-seconds", "1", "--frequencies", "50",
            "--shots", "128", "--eval-episodes", "1", "--no-progress", "--train-backend",
            "exact", "--out", str(tmp_path)]
    assert transfer_matrix.main(argv) == 0
    d = tmp_path / "paper_exact" / "fake_adonis_QB3"
    res = json.loads((d / "transfer.json").read_text())
    assert res["train_backend"] == "exact" and res["train_config"]["model"] == "hybrid_exact"
    cfg = json.loads((tmp_path / "paper_exact" / "train" / "f50Hz" / "agents" / "seed_0"
                      / "config.json").read_text())
    assert cfg["model"] == "hybrid_exact" and cfg["actor_lr"] == 0.05
    assert "exact training" in (d / "summary.md").read_text()
    assert not (tmp_path / "paper").exists()
    assert transfer_matrix.main(argv[:-2] + ["--train-shots", "64", "--out",
                                             str(tmp_path / "y")]) == 2
    assert "shots backend only" in capsys.readouterr().err


@pytest.mark.slow
def test_ansatz_is_trained_and_deployed_on_its_device_noise(tmp_path):
    argv = ["--seeds", "1", "--episodes", "2", "--episode-seconds", "1", "--frequencies", "50",
            "--shots", "128", "--eval-episodes", "1", "--no-progress", "--train-backend",
            "exact", "--ansatz", "hsiao:2", "--mitigate", "--out", str(tmp_path)]
    assert transfer_matrix.main(argv) == 0
    d = tmp_path / "paper_exact_hsiao_q2" / "fake_adonis_QB3-QB1"
    res = json.loads((d / "transfer.json").read_text())
    assert res["ansatz"] == "hsiao:2" and res["train_config"]["ansatz"] == "hsiao:2"
    assert res["noise"]["qubits"] == ["QB3", "QB1"]
    assert res["noise"]["p1_given_0"] == [0.056, 0.021]  # IQMFakeAdonis QB3, QB1 readout
    cfg = json.loads((tmp_path / "paper_exact_hsiao_q2" / "train" / "f50Hz" / "agents"
                      / "seed_0" / "config.json").read_text())
    assert cfg["ansatz"] == "hsiao:2"
