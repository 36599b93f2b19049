"""BehaviorNet: lane nodes and samples against hand-computed geometry, batching that does not leak between scenes,
LaneConv against a plain per-relation loop, training that learns and repeats itself, one-line errors, the CLI."""

import json
import math
import platform
import subprocess
import sys

import numpy as np
import pytest
import torch
from builders import scenario, straight_road, track_from_speeds
from conftest import ROOT, SHIPPED

from cosim.core import Lane, LaneGraph
from cosim.errors import CosimError
from cosim.learning.batch import Radii, collate
from cosim.learning.graph import RELATIONS, scene_nodes
from cosim.learning.labels import LabelSpace, read_labels
from cosim.learning.model import Architecture, BehaviorNet, LaneConv
from cosim.learning.predict import load_model, shipped_dir
from cosim.learning.samples import SampleSettings, load_samples, scenario_samples
from cosim.learning.train import TrainOptions, split_logs, train
from cosim.scenario import find_scenarios, load

REL = {name: i for i, name in enumerate(RELATIONS)}
SMALL = {"hidden": 16, "actor_channels": (8, 16)}


def _chain() -> LaneGraph:
    """A 10-m lane A, its 6-m successor B, and A's left neighbour L (10 m, 3 m to the left)."""
    a = Lane("A", np.array([[0.0, 0.0], [10.0, 0.0]]), 3.0, 10.0, successors=("B",), left="L")
    b = Lane("B", np.array([[10.0, 0.0], [16.0, 0.0]]), 3.0, 10.0, predecessors=("A",))
    left = Lane("L", np.array([[0.0, 3.0], [10.0, 3.0]]), 3.0, 10.0, right="A")
    return LaneGraph((a, b, left))


def _edges(nodes, relation):
    rows = nodes.edges[nodes.edges[:, 2] == REL[relation]]
    return {(int(d), int(s)) for d, s, _ in rows}


def test_lane_nodes_follow_lanegcn_by_hand():
    nodes = scene_nodes(_chain())
    # A: 5 segments of 2 m (nodes 0-4), B: 3 (5-7), L: 5 (8-12); midpoints at 1, 3, ... m
    assert nodes.num == 13
    assert np.allclose(nodes.ctr[:5, 0], [1, 3, 5, 7, 9]) and np.allclose(nodes.ctr[5:8, 0], [11, 13, 15])
    assert np.allclose(nodes.vec[:8], [2.0, 0.0])
    # successor at dilation 1: within lanes plus A's last node -> B's first; dilation 2: exactly two hops
    assert (4, 5) in _edges(nodes, "suc1") and (7, 8) not in _edges(nodes, "suc1")
    assert _edges(nodes, "suc2") >= {(0, 2), (3, 5), (4, 6), (5, 7)} and (0, 1) not in _edges(nodes, "suc2")
    assert _edges(nodes, "pre2") == {(t, s) for s, t in _edges(nodes, "suc2")}
    assert not _edges(nodes, "suc16")  # no path is 16 segments long
    # left: every A node to the L node beside it; L's right back to A
    assert _edges(nodes, "left") == {(i, 8 + i) for i in range(5)}
    assert _edges(nodes, "right") == {(8 + i, i) for i in range(5)}


def _straight_scene(steps=60, history=None):
    graph = straight_road(n_lanes=2, length=400.0)
    ego = track_from_speeds(50.0, 0.0, np.full(steps, 10.0))
    ahead = track_from_speeds(70.0, 0.0, np.full(steps, 8.0))
    far = track_from_speeds(300.0, 3.2, np.full(steps, 8.0))
    return scenario(graph, ego, ["ahead", "far"], [ahead, far], history=history)


def test_samples_are_in_the_ego_frame_by_hand():
    s = _straight_scene()
    samples = scenario_samples(s)
    assert [x.time for x in samples] == [2.0, 3.0, 4.0, 5.0]  # anchors every 1 s once 2 s of log lie before them
    first = samples[0]
    assert first.actor_ids == ("ego", "ahead")  # "far" is 230 m away: outside the 100-m radius
    # at t = 2 s "ahead" started 20 m ahead and has lost (10 - 8) m/s x 2 s
    assert np.allclose(first.actor_ctr[1], [20.0 - 2.0 * 2.0, 0.0], atol=1e-4)
    assert np.allclose(first.actor_hist[0, 1:, :2], [1.0, 0.0], atol=1e-5)  # 10 m/s x 0.1 s per step along x
    assert np.allclose(first.actor_hist[1, 1:, :2], [0.8, 0.0], atol=1e-5)
    assert first.actor_hist[:, 0, 2].sum() == 0 and first.actor_hist[:, 1:, 2].all()
    assert np.allclose(first.actor_attr[0, 2:], [1, 0, 0, 0, 0])
    assert np.allclose(first.actor_attr[1], [4.5, 1.8, 0, 1, 0, 0, 0])  # size, then type "vehicle"
    # the ego is at x = 70: nodes of both lanes with midpoints 1, 3, ..., 169 m lie within 100 m (85 per lane)
    assert np.all(np.hypot(first.lane_ctr[:, 0], first.lane_ctr[:, 1]) <= 100.0)
    assert len(first.lane_ctr) == 2 * 85


def test_samples_are_rotation_invariant():
    """The same scene turned by 90 degrees gives the same sample (ego frame, x along the ego's heading)."""
    from cosim.core import Tracks

    s = _straight_scene()

    def turned(t: Tracks) -> Tracks:
        return Tracks(t.ids, t.types, t.length, t.width, -t.y, t.x, t.yaw + np.pi / 2, -t.vy, t.vx, t.valid)

    lanes = tuple(Lane(lane.id, lane.centerline[:, ::-1] * [-1, 1], lane.width, lane.speed_limit,
                       lane.predecessors, lane.successors, lane.left, lane.right) for lane in s.lane_graph.lanes)
    from dataclasses import replace

    r = replace(s, lane_graph=LaneGraph(lanes), ego=turned(s.ego), agents=turned(s.agents))
    for a, b in zip(scenario_samples(s), scenario_samples(r), strict=True):
        assert np.allclose(a.actor_ctr, b.actor_ctr, atol=1e-4) and np.allclose(a.actor_hist, b.actor_hist, atol=1e-4)
        assert np.allclose(np.sort(a.lane_ctr, axis=0), np.sort(b.lane_ctr, axis=0), atol=1e-3)


def test_leader_channels_by_hand():
    """--leaders: per actor and step, 1 / gap to the nearest same-way actor ahead within its strip, the closing
    displacement (its step's minus the leader's, along its heading) and 1 where it has one; the first three
    channels are the plain sample's."""
    graph = straight_road(n_lanes=2, length=400.0)
    steps = 40
    t = np.arange(steps) * 0.1
    oncoming = (140.0 - 10.0 * t, np.full(steps, 0.5), np.full(steps, np.pi), np.full(steps, -10.0), np.zeros(steps))
    rows = [track_from_speeds(70.0, 0.0, np.full(steps, 8.0)),  # ahead of the ego, 2 m/s slower
            track_from_speeds(55.0, 3.2, np.full(steps, 10.0)),  # the next lane: leads no one, led by no one
            oncoming,  # straight ahead of "ahead" but the other way: not its leader
            track_from_speeds(30.0, 0.0, np.full(steps, 10.0))]  # behind the ego at its speed
    s = scenario(graph, track_from_speeds(50.0, 0.0, np.full(steps, 10.0)), ["ahead", "beside", "oncoming", "behind"],
                 rows)
    plain = scenario_samples(s)[0]
    first = scenario_samples(s, SampleSettings(leaders=True))[0]
    assert first.time == 2.0 and first.actor_ids == ("ego", "ahead", "beside", "oncoming", "behind")
    assert first.actor_hist.shape == (5, 20, 6) and np.array_equal(first.actor_hist[..., :3], plain.actor_hist)
    # at the anchor: the ego at x = 70, "ahead" at 86 (16 m; boxes 4.5 m long: a gap of 11.5 m), "behind" at 50
    lead = first.actor_hist[:, -1, 3:]
    assert np.allclose(lead[0], [1 / 11.5, 1.0 - 0.8, 1.0], atol=1e-5)
    assert np.allclose(lead[4], [1 / 15.5, 0.0, 1.0], atol=1e-5)
    assert not lead[1:4].any()
    # 1.9 s earlier the gap was 2 m/s x 1.9 s wider; no closing at the oldest step (no displacement before it)
    assert np.allclose(first.actor_hist[0, 0, 3:], [1 / (11.5 + 2.0 * 1.9), 0.0, 1.0], atol=1e-5)
    with pytest.raises(CosimError, match="headings"):
        from cosim.learning.samples import build_sample

        build_sample(scene_nodes(graph), SampleSettings(leaders=True), ("ego",), ("ego",), np.array([[4.5, 1.8]]),
                     np.zeros((1, 20)), np.zeros((1, 20)), np.ones((1, 20), bool), 0.0)


def test_a_scenario_without_history_is_refused_in_one_line():
    with pytest.raises(CosimError, match="has no history") as err:
        scenario_samples(_straight_scene(steps=15))
    assert "\n" not in str(err.value)


def test_lane_conv_equals_a_loop_over_relations():
    torch.manual_seed(0)
    sample = scenario_samples(load(SHIPPED / "BOS" / "BOS-intersection-00"))[3]
    batch = collate([sample])
    conv = LaneConv(8)
    x = torch.randn(len(sample.lane_ctr), 8)
    h = conv.self_w(x)
    w = conv.rel_w.weight.view(len(RELATIONS), 8, 8)  # rows of the stacked (14 H -> H) weight per relation
    edges = {tuple(e) for e in sample.lane_edges.tolist()}
    for dst, src, rel in edges:
        h[dst] += w[rel] @ x[src]
    expected = torch.relu(x + conv.out(torch.relu(conv.norm(h))))
    assert torch.allclose(conv(x, batch.lane_adjacency), expected, atol=1e-5)


@pytest.mark.parametrize("head,outputs", [("log", 4), ("agent", 5)])
def test_outputs_do_not_depend_on_the_batch(head, outputs):
    torch.manual_seed(1)
    samples = (scenario_samples(load(SHIPPED / "SIN" / "SIN-intersection-00"))[:3]
               + scenario_samples(load(SHIPPED / "PIT" / "PIT-onramp-01"))[:2])
    net = BehaviorNet(Architecture(head, outputs, **SMALL)).eval()
    with torch.no_grad():
        together = net(collate(samples))
        alone = [net(collate([s])) for s in samples]
    assert torch.allclose(torch.cat(alone), together, atol=1e-5)
    if head == "log":
        assert not torch.allclose(alone[0], alone[3])  # different scenes do give different outputs


@pytest.fixture(scope="module")
def city_fit(tmp_path_factory):
    """A city-level fit file naming three of the shipped cities (its parameters are not what is tested here)."""
    path = tmp_path_factory.mktemp("fits") / "city.json"
    grid = {"v0": [6, 16], "s0": [0.5, 3.5], "T": [0.3, 2.1], "a": [0.5, 2.5], "b": [0.5, 3.5]}
    params = {c: {"v0": 10, "s0": 1.0, "T": 1.5, "a": 1.0, "b": 2.0, "fitted": True} for c in ("BOS", "PIT", "SIN")}
    path.write_text(json.dumps({"level": "city", "grid": grid, "params": params}))
    return path


def _folders():
    """Six shipped logs: the first straight-road and on-ramp log of three cities."""
    return [f for f in find_scenarios([SHIPPED]) if f.parent.name in ("BOS", "PIT", "SIN")
            and any(f.name.endswith(f"{layout}-00") for layout in ("straight3", "onramp"))]


def test_tiny_training_lowers_the_loss_and_repeats_itself(tmp_path, city_fit):
    labels = read_labels("city", city_fit)
    options = TrainOptions(epochs=3, lr=3e-3, batch=8, seed=3, patience=5)
    docs = [train(_folders(), labels, tmp_path / f"m{k}", options, SMALL, progress=False) for k in range(2)]
    history = [h["train_loss"] for h in docs[0]["history"]]
    assert history[-1] < history[0]
    assert docs[0]["history"] == docs[1]["history"]
    a = torch.load(tmp_path / "m0" / "model.pt", weights_only=True)
    b = torch.load(tmp_path / "m1" / "model.pt", weights_only=True)
    assert all(torch.equal(a[k], b[k]) for k in a)
    doc = json.loads((tmp_path / "m0" / "model.json").read_text())
    assert set(doc["labels"]["cities"]) == {"BOS", "PIT", "SIN"} and doc["head"] == "city"
    assert (tmp_path / "m0" / "curve.png").stat().st_size > 1000
    val = set(doc["training"]["val_logs"])
    assert val  # the val logs are named in model.json
    assert doc["training"]["train_logs"] + len(val) == len(_folders())


def _anchor_times() -> dict[str, list[float]]:
    """Every log's anchor times, read from its cached samples."""
    times = {}
    for folder in _folders():
        for s in load_samples(folder, SampleSettings()):
            times.setdefault(s.scenario_id, []).append(s.time)
    return times


def test_a_training_stride_keeps_every_val_anchor_and_the_stride_anchors_of_training_logs(tmp_path, city_fit):
    """--train-every-s 4: training logs give only their anchors at multiples of 4 s, val logs every anchor (read
    again from their folders, as training holds only the stride's samples); counted here from the samples."""
    options = TrainOptions(epochs=1, batch=8, seed=3, train_every_s=4.0)
    doc = train(_folders(), read_labels("city", city_fit), tmp_path / "m", options, SMALL, progress=False)
    val = set(doc["training"]["val_logs"])
    times = _anchor_times()
    assert val and val < set(times)
    assert doc["training"]["val_samples"] == sum(len(times[k]) for k in val)
    assert doc["training"]["train_samples"] == sum(round(t) % 4 == 0 for k in set(times) - val for t in times[k])
    assert 0 < doc["training"]["train_samples"] < sum(len(times[k]) for k in set(times) - val)


@pytest.mark.parametrize("train_every_s", [4.0, 2.0, 1.0])
def test_a_val_stride_keeps_only_the_val_logs_anchors_on_it(tmp_path, city_fit, train_every_s):
    """--val-every-s 4: val logs give only their anchors at multiples of 4 s, whether training reads the same stride
    (no second read), another one (the val folders read again) or every anchor; counted here from the samples."""
    options = TrainOptions(epochs=1, batch=8, seed=3, train_every_s=train_every_s, val_every_s=4.0)
    doc = train(_folders(), read_labels("city", city_fit), tmp_path / "m", options, SMALL, progress=False)
    val = set(doc["training"]["val_logs"])
    times = _anchor_times()
    assert doc["training"]["val_samples"] == sum(round(t) % 4 == 0 for k in val for t in times[k])
    assert 0 < doc["training"]["val_samples"] < sum(len(times[k]) for k in val)
    assert doc["training"]["train_samples"] == sum(round(t) % round(train_every_s) == 0
                                                   for k in set(times) - val for t in times[k])


def test_samples_kept_off_a_stride_do_not_hold_their_folders_other_anchors(city_fit):
    """A kept sample of a thinned folder owns its arrays (equal to the cached ones), so the dropped anchors' memory
    is freed; a folder kept whole keeps the cache's views."""
    from cosim.learning.train import read_examples

    folder = _folders()[0]
    labels = read_labels("city", city_fit)
    whole = load_samples(folder, SampleSettings())
    thinned, _, _ = read_examples([folder], SampleSettings(), labels, None, lambda t: round(t) % 4 == 0, False)
    everything, _, _ = read_examples([folder], SampleSettings(), labels, None, lambda t: True, False)
    assert 0 < len(thinned) < len(everything) == len(whole)
    by_time = {s.time: s for s in whole}
    for e in thinned:
        for name in ("actor_hist", "lane_ctr", "lane_edges"):
            mine, cached = getattr(e.sample, name), getattr(by_time[e.sample.time], name)
            assert np.array_equal(mine, cached) and mine.base is None
    assert everything[1].sample.lane_ctr.base is not None  # views into the folder's one array


def test_the_log_heads_label_space_keeps_how_its_clusters_assigned_logs(tmp_path, city_fit):
    """model.json's labels say whether the clusters file labelled logs by nearest centroid or by least cost (so that
    an evaluation labels new logs alike); files from before the choice read as nearest."""
    log_fit = tmp_path / "log.json"
    log_fit.write_text(json.dumps({"level": "log", "grid": json.loads(city_fit.read_text())["grid"], "params": {}}))
    centroid = {"v0": 10.0, "s0": 1.0, "T": 1.5, "a": 1.0, "b": 2.0}
    doc = {"centroids": [centroid, {**centroid, "T": 0.9}], "labels": {"x": 1}, "mean": [0] * 5, "std": [1] * 5}
    for extra, rule, window in (({}, "nearest", 0.0), ({"assignment": "least-cost", "window_s": 5.0}, "least-cost",
                                                       5.0)):
        clusters = tmp_path / f"{rule}.json"
        clusters.write_text(json.dumps({**doc, **extra}))
        space = read_labels("log", log_fit, clusters).space
        assert (space.assignment, space.window_s) == (rule, window)
        written = space.to_dict()
        assert written.get("assignment", "nearest") == rule
        again = LabelSpace.from_dict("log", written)
        assert (again.assignment, again.window_s) == (rule, window)


def test_split_keeps_every_log_on_one_side_and_every_city_on_both():
    logs = {f"{c}-{i}": c for c in "ABC" for i in range(10)}
    train_logs, val_logs = split_logs(logs, 0.2, seed=5)
    assert not train_logs & val_logs and train_logs | val_logs == set(logs)
    assert {logs[k] for k in val_logs} == {"A", "B", "C"}
    assert split_logs(logs, 0.2, seed=5) == (train_logs, val_logs)


def test_bad_inputs_give_one_line_errors(tmp_path, city_fit):
    with pytest.raises(CosimError, match="no such fits file"):
        read_labels("city", tmp_path / "missing.json")
    with pytest.raises(CosimError, match="--level log"):
        read_labels("log", city_fit)
    with pytest.raises(CosimError, match="--clusters"):
        log_fit = tmp_path / "log.json"
        log_fit.write_text(json.dumps({"level": "log", "grid": json.loads(city_fit.read_text())["grid"],
                                       "params": {}}))
        read_labels("log", log_fit)
    clusters = tmp_path / "clusters.json"
    centroid = {"v0": 10.0, "s0": 1.0, "T": 1.5, "a": 1.0, "b": 2.0}
    clusters.write_text(json.dumps({"centroids": [centroid], "labels": {"x": 0}, "mean": [0] * 5, "std": [1] * 5,
                                    "assignment": "closest"}))
    with pytest.raises(CosimError, match="unknown cluster assignment 'closest'"):
        read_labels("log", log_fit, clusters)
    model = tmp_path / "m"
    train(_folders()[:4], read_labels("city", city_fit), model, TrainOptions(epochs=1, batch=8), SMALL,
          progress=False)
    doc = json.loads((model / "model.json").read_text())
    doc["architecture"]["hidden"] = 24
    (model / "model.json").write_text(json.dumps(doc))
    with pytest.raises(CosimError, match="another architecture") as err:
        load_model(model)
    assert "\n" not in str(err.value)
    with pytest.raises(CosimError, match="not a model directory"):
        load_model(tmp_path)
    with pytest.raises(CosimError, match="unknown shipped model"):
        load_model("shipped:trajectory")


def test_sample_cache_is_keyed_by_content(tmp_path):
    import shutil

    folder = tmp_path / "scene"
    shutil.copytree(SHIPPED / "LAS" / "LAS-straight3-00", folder)
    first = load_samples(folder, cache=tmp_path / "cache")
    again = load_samples(folder, cache=tmp_path / "cache")
    assert len(list((tmp_path / "cache").iterdir())) == 1
    assert all(np.array_equal(a.lane_edges, b.lane_edges) and np.array_equal(a.actor_hist, b.actor_hist)
               and a.actor_ids == b.actor_ids for a, b in zip(first, again, strict=True))
    coarse = load_samples(folder, SampleSettings(radius_m=50.0), cache=tmp_path / "cache")
    assert len(list((tmp_path / "cache").iterdir())) == 2 and len(coarse[0].lane_ctr) < len(first[0].lane_ctr)


def test_train_and_predict_from_the_command_line(tmp_path, city_fit):
    scenes = tmp_path / "scenes"
    for f in _folders()[:6]:
        import shutil

        shutil.copytree(f, scenes / f.name)
    run = [sys.executable, "-m", "cosim.cli"]
    out = subprocess.run([*run, "train", scenes, "--head", "city", "--fits", city_fit, "--out", tmp_path / "m",
                          "--epochs", "1", "--hidden", "16", "--actor-channels", "8,16", "--a2a-radius", "20",
                          "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    arch = json.loads((tmp_path / "m" / "model.json").read_text())["architecture"]
    assert arch["actor_channels"] == [8, 16] and arch["radii"]["a2a"] == 20.0 and arch["hidden"] == 16
    out = subprocess.run([*run, "predict", tmp_path / "m", scenes, "--out", tmp_path / "pred.json", "--report",
                          tmp_path / "report", "--quiet"], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    pred = json.loads((tmp_path / "pred.json").read_text())
    assert pred["head"] == "city" and len(pred["scenarios"]) == 6
    anchor = next(iter(pred["scenarios"].values()))["anchors"][0]
    assert anchor["label"] in ("BOS", "PIT", "SIN") and abs(sum(anchor["probs"].values()) - 1) < 1e-3
    assert set(anchor["params"]) == {"v0", "s0", "T", "a", "b"}
    report = json.loads((tmp_path / "report" / "evaluation.json").read_text())
    assert report["logs"] == 6 and sum(sum(r.values()) for r in report["confusion"].values()) == 6
    bad = subprocess.run([*run, "train", scenes, "--head", "city", "--fits", tmp_path / "nope.json", "--out",
                          tmp_path / "m2"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "nope.json" in bad.stderr
    assert not (tmp_path / "m2").exists()
    for option, value in (("--a2a-radius", "0"), ("--actor-channels", "8,x"), ("--val-every-s", "0.5"),
                          ("--val-every-s", "50")):
        bad = subprocess.run([*run, "train", scenes, "--head", "city", "--fits", city_fit, "--out", tmp_path / "m2",
                              option, value, "--quiet"], capture_output=True, text=True, cwd=ROOT)  # no bars
        assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and option in bad.stderr
        assert not (tmp_path / "m2").exists()


def test_fusion_pairs_are_those_within_the_radii_by_hand():
    sample = load_samples(_folders()[0])[0]
    radii = Radii(a2l=7.13, l2a=6.07, a2a=21.7)  # no pair near these distances
    batch = collate([sample, sample], radii)
    actors, lanes = sample.actor_ctr.astype(np.float64), sample.lane_ctr.astype(np.float64)
    a, n = len(actors), len(lanes)

    def within(targets, sources, radius):
        distances = [[math.dist(t, s) for s in sources] for t in targets]
        assert all(abs(d - radius) > 1e-3 for row in distances for d in row)  # no pair on the boundary
        return [(i, j) for i, row in enumerate(distances) for j, d in enumerate(row) if d <= radius]

    for got, expected, offset in ((batch.a2a, within(actors, actors, 21.7), (a, a)),
                                  (batch.a2l, within(lanes, actors, 7.13), (n, a)),
                                  (batch.l2a, within(actors, lanes, 6.07), (a, n))):
        second = [(i + offset[0], j + offset[1]) for i, j in expected]  # the second scene's, after the first's
        assert [tuple(p) for p in got.tolist()] == expected + second
    assert 0 < len(batch.a2a) < 2 * a * a  # the radius leaves some pairs out


@pytest.mark.parametrize("head", ["city", "log", "agent"])
def test_shipped_checkpoint_reproduces_its_recorded_test_predictions(head):
    """Each shipped checkpoint, run on the shipped set it was evaluated on, concludes what its model.json says."""
    from cosim.learning.evaluate import prediction_digest
    from cosim.learning.predict import predict

    doc = json.loads((shipped_dir() / head / "model.json").read_text())
    recorded = doc["metrics"]["test"]
    pred = predict(f"shipped:{head}", find_scenarios([ROOT / recorded["scenarios"]]), progress=False)
    again = prediction_digest(pred)
    assert set(again) == set(recorded["predicted"])
    for sid, value in recorded["predicted"].items():
        if head == "agent":
            assert again[sid] == pytest.approx(value, abs=2e-3), sid
        else:
            assert again[sid] == value, sid
    if head == "city":
        from cosim.learning.evaluate import evaluate_prediction

        folders = find_scenarios([ROOT / recorded["scenarios"]])
        report = evaluate_prediction(pred, doc, folders)
        assert report["log_accuracy"] == recorded["log_accuracy"] and report["confusion"] == recorded["confusion"]


def test_best_cluster_accuracy_by_hand():
    """Training logs: style A in clusters 3, 3, 5; style B in 5 and 2 (a tie: the lower id, 2). Evaluated: A in 3
    (hit), A in 5 (miss), B in 2 (hit), C, unseen, in 7 (the fallback 7: hit), B in 5 (miss): 3 of 5."""
    from cosim.learning.evaluate import best_cluster_accuracy

    train = [("A", 3), ("A", 3), ("A", 5), ("B", 5), ("B", 2)]
    evaluated = [("A", 3), ("A", 5), ("B", 2), ("C", 7), ("B", 5)]
    assert best_cluster_accuracy(train, evaluated, fallback=7) == pytest.approx(3 / 5)


def test_best_city_accuracy_by_hand():
    from cosim.learning.evaluate import best_city_accuracy

    mixtures = {"A": {"x": 0.8, "y": 0.2}, "B": {"x": 0.3, "y": 0.7}, "C": {"x": 0.5, "y": 0.5}}
    # knowing the style: x -> A (0.8), y -> B (0.7): (0.8 + 0.7) / 3 cities
    assert best_city_accuracy(mixtures) == pytest.approx(1.5 / 3)
    # C drives on the left: it is told apart by its side alone
    assert best_city_accuracy(mixtures, frozenset({"C"})) == pytest.approx((1.0 + 0.8 + 0.7) / 3)


_FREED_HEAP = """
import ctypes, sys
class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                      "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
if sys.argv[1] == "tuned":
    from cosim.learning.allocator import keep_freed_memory
    assert keep_freed_memory()
block = bytearray(20 << 20)  # 20 MB through malloc
del block
print(libc.mallinfo2().fordblks)
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the allocator setting is glibc's")
def test_the_allocator_setting_keeps_a_freed_block_for_reuse():
    """glibc gives a freed 20-MB block straight back to the system by default (it came from mmap); once
    keep_freed_memory has run, the block stays in the heap as free space for the next forward pass."""
    def free_heap(mode: str) -> int:
        out = subprocess.run([sys.executable, "-c", _FREED_HEAP, mode], capture_output=True, text=True, check=True)
        return int(out.stdout.strip())

    assert free_heap("default") < (10 << 20)
    assert free_heap("tuned") >= (20 << 20)
