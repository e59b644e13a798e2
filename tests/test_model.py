
import numpy as np
import pytest
import torch

from armfilter.data import GenerationConfig, generate
from armfilter.exact import ExactChecker
from armfilter.network import FeatureBuilder, FeatureLayout, LayoutMismatchError, Prefilter, VoxelGrid
from armfilter.network.checkpoint import CheckpointError, load_model, read_checkpoint, save_model
from armfilter.network.model import CollisionDepthNet, FastNet, KANLinear, NetConfig
from armfilter.scenes import Scene
from armfilter.training import TrainConfig, train
from armfilter.training.evaluate import by_depth, choose_threshold, confusion, metrics, sweep
from armfilter.training.train import weighted_mse


@pytest.fixture(scope="module")
def features(panda):
    return FeatureBuilder(panda, VoxelGrid(panda, Scene.random(2)))(panda.sample(512, 0))


def cox_de_boor(layer: KANLinear, x: torch.Tensor) -> torch.Tensor:
    """Reference: the B-spline bases (B, in, grid + order) by the Cox-de Boor recursion over all knots."""
    g = layer.knots
    x = x.unsqueeze(-1)
    b = ((x >= g[:-1]) & (x < g[1:])).to(x.dtype)
    for p in range(1, layer.spline_order + 1):
        b = ((x - g[:-(p + 1)]) / (g[p:-1] - g[:-(p + 1)]) * b[..., :-1]
             + (g[p + 1:] - x) / (g[p + 1:] - g[1:-p]) * b[..., 1:])
    return b


@pytest.mark.parametrize("order", [1, 2, 3])
def test_closed_form_bases_and_gradients_equal_cox_de_boor(order):
    torch.manual_seed(order)
    layer = KANLinear(5, 3, grid_size=4, spline_order=order)
    x = torch.linspace(-2.5, 2.5, 1000).reshape(-1, 5).requires_grad_()
    bases = layer.bases(x)
    reference = cox_de_boor(layer, x)
    assert torch.allclose(bases, reference, atol=1e-6)
    inside = (x > -1) & (x < 1)
    assert torch.allclose(bases.sum(-1)[inside], torch.ones(()), atol=1e-6)  # partition of unity
    out = layer(x)
    expected = (torch.nn.functional.silu(x) @ layer.base_weight.t()
                + cox_de_boor(layer, x).reshape(len(x), -1) @ layer.scaled_spline_weight().reshape(3, -1).t())
    assert torch.allclose(out, expected, atol=1e-5)
    weights = [x, layer.base_weight, layer.spline_weight, layer.spline_scale]
    got = torch.autograd.grad(out.square().sum(), weights)
    want = torch.autograd.grad(expected.square().sum(), weights)
    for a, b in zip(got, want):
        assert torch.allclose(a, b, atol=1e-4 * max(1.0, float(b.abs().max())))


@pytest.mark.parametrize("config", [NetConfig(head="kan"), NetConfig(head="mlp"), NetConfig(head="kan", grid_size=5, spline_order=3)],
                         ids=["kan", "mlp", "kan-5-3"])
def test_fast_path_equals_training_path(features, config):
    torch.manual_seed(0)
    net = CollisionDepthNet(config).eval()
    x = torch.from_numpy(features)
    with torch.no_grad():
        reference = net(x)
    assert (FastNet(net)(x) - reference).abs().max() < 1e-4
    assert (FastNet(net, torch.bfloat16)(x) - reference).abs().max() < 2e-2  # bf16: coarse, by design


def test_metrics_on_hand_made_arrays():
    bodies = ("a", "b")
    true = np.array([[0.02, -0.01], [-0.01, -0.01], [0.05, 0.01], [-0.005, 0.0]])
    pred = np.array([[0.01, 0.001], [-0.01, -0.02], [-0.002, 0.02], [0.003, -0.01]])
    m = metrics(pred, true, bodies, threshold=0.0)
    # body a: TP (row 0), TN (1), FN (2), FP (3); body b: FP (0), TN (1), TP (2), TN (3: 0.0 is not > 0)
    assert m["link"] == {**m["link"], "TP": 2, "FN": 1, "FP": 2, "TN": 3}
    assert m["link"]["recall"] == pytest.approx(2 / 3) and m["link"]["precision"] == pytest.approx(0.5)
    assert m["link"]["accuracy"] == pytest.approx(5 / 8)
    assert m["link_per_body"]["b"]["TP"] == 1 and m["link_per_body"]["b"]["FP"] == 1
    # states: 0 colliding & flagged (TP), 1 free & not (TN), 2 colliding & flagged (TP), 3 free & flagged (FP)
    assert (m["state"]["TP"], m["state"]["FN"], m["state"]["FP"], m["state"]["TN"]) == (2, 0, 1, 1)
    assert m["mse"] == pytest.approx(np.mean((pred - true) ** 2))
    rows = sweep(pred, true, thresholds=[0.0, 0.005])
    assert rows[1]["state_false_flag_rate"] == 0.0 and rows[0]["state_false_flag_rate"] == 0.5
    assert choose_threshold(rows, 0.01)["threshold"] == 0.005
    assert np.isnan(confusion(np.array([True]), np.array([False]))["recall"])  # no collisions: undefined


def test_decisions_by_depth_band():
    """Links put in bands by their true depth or clearance (float32 labels, as stored: the free
    label -0.01 lands in the 'clear by 1 cm or more' band) and the share flagged in each."""
    true = np.float32([[0.0005, 0.0005, 0.003, 0.02], [-0.0005, -0.01, -0.01, 0.0]])
    pred = np.float32([[-0.001, 0.001, 0.002, 0.03], [0.001, -0.01, 0.002, -0.002]])
    rows = {(r["kind"], r["from_m"]): r for r in by_depth(pred, true)}
    assert rows[("depth", 0.0)]["links"] == 2 and rows[("depth", 0.0)]["flagged"] == 0.5
    assert rows[("depth", 0.002)]["flagged"] == 1.0 and rows[("depth", 0.01)]["share"] == 0.25
    assert rows[("clearance", 0.0)]["links"] == 2 and rows[("clearance", 0.0)]["flagged"] == 0.5  # -0.0005 and 0
    assert rows[("clearance", 0.01)]["links"] == 2 and rows[("clearance", 0.01)]["flagged"] == 0.5
    assert sum(r["links"] for r in rows.values()) == true.size


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    generate(GenerationConfig("panda", envs=5, states=256, seed=1), out, progress=False)
    return out


def test_tiny_training_run_decreases_the_loss_and_resumes(tiny_dataset, tmp_path, panda):
    config = TrainConfig(epochs=3, batch_size=128, lr=0.002, seed=0)
    info = train(tiny_dataset, tmp_path / "run", NetConfig(head="mlp"), config, progress=False)
    log = info["log"]
    assert log[-1]["train_mse"] < log[0]["train_mse"]
    for name in ("model.pt", "checkpoint.pt", "log.csv", "log.json", "loss.png"):
        assert (tmp_path / "run" / name).is_file()
    longer = TrainConfig(epochs=3, batch_size=128, lr=0.002, seed=0)
    again = train(tiny_dataset, tmp_path / "run", NetConfig(head="mlp"), longer, resume=True, progress=False)
    assert len(again["log"]) == 3  # already complete: nothing more to do
    with pytest.raises(ValueError, match="other settings"):
        train(tiny_dataset, tmp_path / "run", NetConfig(head="kan"), longer, resume=True, progress=False)


def test_weighted_mse_counts_a_colliding_links_shortfall_miss_weight_times():
    """Against the sum written out element by element: only a colliding link (true depth > 0)
    predicted below its depth is weighted; weight 1 is torch's MSE."""
    pred = torch.tensor([[0.01, -0.02], [0.003, 0.0], [-0.01, 0.05]])
    true = torch.tensor([[0.02, -0.01], [0.001, 0.0], [-0.03, 0.04]])
    terms = []
    for p, t in zip(pred.flatten().tolist(), true.flatten().tolist()):
        terms.append((3.0 if t > 0 and p < t else 1.0) * (p - t) ** 2)
    assert weighted_mse(pred, true, 3.0).item() == pytest.approx(sum(terms) / len(terms), rel=1e-6)
    assert weighted_mse(pred, true, 1.0).item() == pytest.approx(torch.nn.functional.mse_loss(pred, true).item())
    with pytest.raises(ValueError, match="miss_weight must be at least 1"):
        TrainConfig(miss_weight=0.5)


def test_fine_tuning_starts_from_the_model_and_a_miss_weight_raises_colliding_predictions(tiny_dataset, tmp_path):
    """--init: the run starts where the model ended (its first epoch's loss is far below a fresh
    run's); the same epoch with misses weighted 10x predicts colliding links deeper than with
    plain MSE; a model that held out other environments of this dataset is refused."""
    from armfilter.data import Dataset

    base = train(tiny_dataset, tmp_path / "base", NetConfig(head="mlp"), TrainConfig(epochs=4, batch_size=128),
                 progress=False)
    data = Dataset(tiny_dataset)
    x, y = (np.concatenate(a) for a in zip(*(data.load(k)[:2] for k in data.envs)))
    colliding = y > 0
    shortfall = {}
    for weight in (1.0, 10.0):
        run = tmp_path / f"w{weight:g}"
        info = train(tiny_dataset, run, config=TrainConfig(epochs=1, batch_size=128, lr=0.001, miss_weight=weight),
                     init=tmp_path / "base" / "model.pt", progress=False)
        assert info["init"]["sha256"] == read_checkpoint(tmp_path / "base" / "model.pt")["sha256"]
        net, _ = load_model(run / "model.pt", data.robot, data.layout)
        with torch.no_grad():
            pred = net(torch.from_numpy(x)).numpy()
        shortfall[weight] = float(np.mean((y - pred)[colliding]))
        if weight == 1.0:
            assert info["log"][0]["train_mse"] < 0.5 * base["log"][0]["train_mse"]
    assert shortfall[10.0] < shortfall[1.0]
    with pytest.raises(ValueError, match="its training environments would be in this run's test split"):
        train(tiny_dataset, tmp_path / "split", config=TrainConfig(epochs=1, split_seed=1),
              init=tmp_path / "base" / "model.pt", progress=False)


def test_checkpoint_round_trip_and_refusals(tmp_path, panda, xarm7, features):
    torch.manual_seed(1)
    net = CollisionDepthNet(NetConfig()).eval()
    layout = FeatureBuilder(panda, VoxelGrid(panda, Scene(()))).layout
    path = tmp_path / "m.pt"
    save_model(path, net, layout, panda, {"note": "test"})
    loaded, payload = load_model(path, panda, layout)
    x = torch.from_numpy(features)
    with torch.no_grad():
        assert torch.equal(loaded(x), net(x))
    assert payload["info"]["note"] == "test"
    with pytest.raises(LayoutMismatchError, match="was made for robot 'panda'"):
        load_model(path, xarm7)
    other = FeatureLayout.from_dict({**layout.to_dict(), "patch_sizes": [3] * 8})
    with pytest.raises(LayoutMismatchError, match="patch_sizes"):
        load_model(path, panda, other)
    raw = bytearray(path.read_bytes())
    (tmp_path / "cut.pt").write_bytes(bytes(raw[: len(raw) // 2]))
    with pytest.raises(CheckpointError, match="cut.pt: not a readable checkpoint"):
        read_checkpoint(tmp_path / "cut.pt")
    (tmp_path / "other.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError):
        read_checkpoint(tmp_path / "other.pt")


def test_shipped_models_load_and_predict_what_the_exact_checker_finds(any_robot):
    """Every built-in robot has a shipped model; on a random scene it never saw, it finds most
    colliding states (exact depths as the reference) and flags few free ones at threshold 0."""
    robot = any_robot
    prefilter = Prefilter.load(robot.name)
    assert prefilter.robot.fingerprint == robot.fingerprint
    scene = Scene.random(11)
    prefilter.set_scene(scene)
    q = robot.sample(1500, 3)
    depths = prefilter.predict(q)
    assert depths.shape == (1500, len(robot.bodies)) and depths.dtype == np.float32
    with ExactChecker(robot, scene) as checker:
        colliding = checker.depths(q).max(axis=1) > 0
    predicted = depths.max(axis=1) > 0
    assert 200 < colliding.sum() < 1300, "the sample must hold both free and colliding states"
    assert (predicted & colliding).sum() / colliding.sum() > 0.9
    assert (predicted & ~colliding).sum() / (~colliding).sum() < 0.1
    info = prefilter.info
    assert info["test_mse"] < 1.48e-4 and info["train_states"] >= 800_000 and -0.005 <= prefilter.threshold < 0.02


def test_shipped_models_record_no_path_of_the_machine_that_made_them():
    """A user's machine has none of the maker's folders: no string in a shipped checkpoint (its
    robot record, layout and info) is an absolute path."""
    from armfilter.network.prefilter import shipped_models

    def strings(value):
        if isinstance(value, dict):
            for v in value.values():
                yield from strings(v)
        elif isinstance(value, (list, tuple)):
            for v in value:
                yield from strings(v)
        elif isinstance(value, str):
            yield value

    for name, path in shipped_models().items():
        payload = read_checkpoint(path)
        found = [s for s in strings({k: v for k, v in payload.items() if k != "state_dict"}) if s.startswith("/")]
        assert not found, (name, found)


@pytest.mark.parametrize("head, clearance", [("mlp", 0.01), ("kan", 0.01), ("mlp", 0.05)])
def test_sparse_training_inputs_give_the_dense_networks_outputs_and_gradients(panda, tmp_path, head, clearance):
    """Dataset.batches(sparse=True) through SparseForward: the same inputs as the dense batches
    (FeatureBuilder), so the same outputs and weight gradients, on a generated dataset (with
    the default voxel clearance and a wider one)."""
    from armfilter.data import Dataset, GenerationConfig, generate
    from armfilter.training.train import SparseForward

    generate(GenerationConfig("panda", envs=3, states=40, seed=5, clearance=clearance), tmp_path, progress=False)
    data = Dataset(tmp_path)
    assert data.layout.clearance == data.builder.grid.clearance == clearance
    torch.manual_seed(0)
    net = CollisionDepthNet(NetConfig(head=head))
    forward = SparseForward(net, data.layout, torch.device("cpu"))
    dense = list(data.batches(data.envs, batch_size=50, shuffle=True, seed=3))
    sparse = list(data.batches(data.envs, batch_size=50, shuffle=True, seed=3, sparse=True))
    assert len(dense) == len(sparse) == 3
    for (x, y), (inputs, y2) in zip(dense, sparse):
        assert torch.equal(y, y2)
        assert (forward.dense(inputs) - x).abs().max() < 1e-6  # the same inputs, up to FK rounding
        net.zero_grad()
        reference = net(x)
        torch.nn.functional.mse_loss(reference, y).backward()
        grads = [p.grad.clone() for p in net.parameters()]
        net.zero_grad()
        out = forward(inputs)
        torch.nn.functional.mse_loss(out, y).backward()
        assert (out - reference).abs().max() < 1e-5
        for g, p in zip(grads, net.parameters()):
            assert (p.grad - g).abs().max() <= 1e-5 * max(1.0, float(g.abs().max()))
