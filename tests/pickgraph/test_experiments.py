"""The paper's experiments at tiny sizes (--quick): each runs end to end, writes its results, table and
plots, resumes without redoing anything, and the ablation hooks do what they claim."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from pickgraph.cli import main
from pickgraph.experiments.command import DESCRIPTIONS
from pickgraph.experiments.configuration import EXPERIMENTS, experiment
from pickgraph.experiments.paper import PAPER_TABLE2
from pickgraph.experiments.report import versus
from pickgraph.experiments.runner import Plan, run_plan
from pickgraph.experiments.single_gnn import SingleGNNPlanner
from pickgraph.experiments.specs import ModelSpec
from pickgraph.experiments.store import Store
from pickgraph.policy.evaluation import Summary
from pickgraph.policy.features import encode, mark_chosen, reachable_column
from pickgraph.policy.generator import TaskSpec, sample_task
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.policy.planner import Planner
from pickgraph.policy.rules import TaskState
from pickgraph.policy.training import TrainConfig, train
from pickgraph.policy.training_data import DataConfig
from tests.helpers import REPO

PLOTS = {"table1": ["table1_heatmap.png"], "fig4": ["fig4.png"], "ablations": ["training_curves.png"]}


@pytest.fixture(scope="module")
def dirs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("experiments")
    return root / "out", root / "models"


def _run(name: str, dirs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> str:
    out, models = dirs
    code = main(["experiment", name, "--quick", "--quiet", "--out", str(out), "--models", str(models)])
    assert code == 0
    return capsys.readouterr().out


# table1 first: fig4 and ablations reuse its models.
@pytest.mark.parametrize("name", ["table1", "fig4", "table2", "table3", "ablations", "beyond"])
def test_each_experiment_runs_quick_and_writes_results_table_and_plots(name, dirs, capsys):
    printed = _run(name, dirs, capsys)
    folder = dirs[0] / f"{name}-quick"
    data = json.loads((folder / "results.json").read_text())
    assert data["complete"] and data["quick"]
    exp = experiment(name, quick=True)
    assert len(data["rows"]) == len(exp.rows)
    for row in data["rows"]:
        result = row["result"]
        for metric in ("accuracy_replay", "accuracy_end_of_episode", "strict_accuracy"):
            assert 0.0 <= result[metric]["mean"] <= 1.0
        assert 0.0 <= result["completion_raw"] <= result["completion_guarded"] <= 1.0
        assert result["runs"] == 4
    table = (folder / f"{name}.md").read_text()
    for column in ("acc. replay", "paper", "strict acc.", "done (raw)", "done (guard)"):
        assert column in table
    assert "Partial" not in table
    for plot in PLOTS.get(name, []):
        assert (folder / plot).stat().st_size > 1000
    assert "estimated" in printed


def test_fig4_and_ablations_reuse_table1_models(dirs, capsys):
    # Run after the parametrised test: every model and evaluation is already there.
    for name in ("fig4", "ablations"):
        printed = _run(name, dirs, capsys)
        assert "trained 0 models, ran 0 evaluations" in printed


def test_a_finished_evaluation_is_read_back_not_redone(dirs):
    out, models = dirs
    exp = experiment("table3", quick=True)
    store = Store(out, models)
    before = {row.eval: store.result(row.eval) for row in exp.rows}
    report = run_plan(exp.models, exp.evals, store, "table3", progress=False, log=lambda _: None)
    assert report.trained == [] and report.evaluated == []
    assert {row.eval: store.result(row.eval) for row in exp.rows} == before
    # A removed evaluation is redone, and only that one (with the same tasks: the same result).
    removed = exp.rows[0].eval
    store.eval_path(removed).unlink()
    report = run_plan(exp.models, exp.evals, store, "table3", progress=False, log=lambda _: None)
    assert report.trained == [] and report.evaluated == [removed.key]
    assert store.result(removed) == before[removed]


def test_no_train_evaluates_only_the_models_that_are_there(tmp_path):
    store = Store(tmp_path / "out", tmp_path / "models")
    table3 = experiment("table3", quick=True)
    report = run_plan(table3.models, table3.evals, store, "t", progress=False, log=print, train=False)
    assert report.trained == [] and report.evaluated == []
    shipped = experiment("beyond", quick=True).rows[0].eval  # a shipped model: always there
    report = run_plan([], [shipped], store, "b", progress=False, log=print, train=False)
    assert report.trained == [] and report.evaluated == [shipped.key]


def test_keys_name_the_whole_configuration():
    base = ModelSpec()
    variants = [
        base,
        ModelSpec(demos=300),
        ModelSpec(layers=4),
        ModelSpec(max_objects=8),
        ModelSpec(types=5),
        ModelSpec(conv="gat"),
        ModelSpec(reachability_input=False),
        ModelSpec(seed=1),
        ModelSpec(patience=10),
    ]
    assert len({v.key for v in variants}) == len(variants)


def test_a_grid_of_hours_says_so_before_it_starts():
    spec = ModelSpec()
    plan = Plan([spec], [spec], [], {spec.key: 5400.0}, {}, {"sage": 1e-6})
    assert "1 h 30 min" in plan.describe("big") and "takes hours" in plan.describe("big")
    small = Plan([spec], [spec], [], {spec.key: 600.0}, {}, {"sage": 1e-6})
    assert "10 min" in small.describe("small") and "hours" not in small.describe("small")


def test_the_paper_difference_is_flagged_beyond_the_papers_std_only():
    assert versus(Summary(0.80, 0.1), (0.87, 0.11)) == "-0.070"
    assert versus(Summary(0.70, 0.1), (0.87, 0.11)) == "-0.170 (beyond std)"
    assert versus(Summary(0.70, 0.1), (0.87, None)) == "-0.170"
    assert versus(Summary(0.70, 0.1), None) == "—"
    # As read from the paper's text: each replay value is at least its end-of-episode value.
    for by_types in PAPER_TABLE2.values():
        assert all(replay[0] >= eoe[0] for replay, eoe in by_types.values())


@pytest.mark.parametrize("later_ties", [False, True])
def test_later_ties_keeps_the_latest_of_equally_good_epochs(later_ties):
    config = TrainConfig(
        policy=PolicyConfig(n_types=1, layers=1, hidden=8),
        data=DataConfig(demos=6, max_types=1, max_objects=3),
        epochs=6,
        min_epochs=6,
        later_ties=later_ties,
    )
    _, summary = train(config)
    accuracies = [h["validation_accuracy"] for h in summary["history"]]
    best = [epoch for epoch, acc in enumerate(accuracies, 1) if acc == max(accuracies)]
    assert len(best) > 1  # one type: validation saturates, so there are ties to break
    assert summary["best_epoch"] == (best[-1] if later_ties else best[0])


def _scene_and_features(n_types: int = 3, seed: int = 0):
    rng = np.random.default_rng(seed)
    scene = sample_task(TaskSpec(type_slots=n_types, types=(2, 3), objects=(8, 8)), rng)
    return scene, encode(scene, TaskState.of(scene), n_types)


@pytest.mark.parametrize("conv", ["sage", "gat"])
def test_a_model_without_reachability_input_never_sees_the_column(conv):
    config = TrainConfig(
        policy=PolicyConfig(n_types=3, conv=conv, layers=2, hidden=16, reachability_input=False),
        data=DataConfig(demos=10, max_types=3, max_objects=5),
        epochs=2,
        min_epochs=2,
    )
    policy, _ = train(config)
    column = reachable_column(3)
    first = policy.gnn_obj.convs[0]
    assert all(float(w.detach()[:, column].abs().max()) == 0.0 for w in first.parameters() if w.ndim == 2)
    assert float(first.root.weight.detach().abs().sum()) > 0.0  # the other inputs did train
    _, features = _scene_and_features()
    flipped = features.copy()
    flipped[:, column] = 1.0 - flipped[:, column]
    x, mask = torch.from_numpy(np.stack([features, flipped])), torch.ones(2, len(features))
    for net in (policy.gnn_obj, policy.gnn_goal):
        with torch.no_grad():
            logits = net(x, mask)
        assert torch.allclose(logits[0], logits[1])
    torch.manual_seed(0)
    seeing = TwoGNNPolicy(config.policy.model_copy(update={"reachability_input": True}))
    with torch.no_grad():
        logits = seeing.gnn_obj(x, mask)
    assert not torch.allclose(logits[0], logits[1])


@pytest.mark.parametrize("which", ["obj_alone", "goal_alone"])
def test_a_single_gnn_chooses_object_and_goal_from_one_unmarked_pass(which):
    torch.manual_seed(1)
    policy = TwoGNNPolicy(PolicyConfig(n_types=3, layers=2, hidden=16))
    card = {"model_id": "test"}
    scene, features = _scene_and_features()
    net = policy.gnn_obj if which == "obj_alone" else policy.gnn_goal
    with torch.no_grad():
        logits = net(torch.from_numpy(features)[None], torch.ones(1, len(features)))[0].numpy()
    n_o = scene.n_objects
    decision = SingleGNNPlanner(policy, card, which).decide(scene, guard=False)  # type: ignore[arg-type]
    assert decision.object.id == scene.ids[int(logits[:n_o].argmax())]
    assert decision.goal.id == scene.ids[n_o + int(logits[n_o:].argmax())]
    # The cascade differs: its goal pass sees the chosen object marked.
    cascade = Planner(policy, card, guard=False).decide(scene, guard=False)
    marked = mark_chosen(features, n_o, scene.ids.index(cascade.object.id), 3)
    with torch.no_grad():
        goal_logits = policy.gnn_goal(torch.from_numpy(marked)[None], torch.ones(1, len(marked)))[0]
    assert cascade.goal.id == scene.ids[n_o + int(goal_logits[n_o:].argmax())]


def test_the_guard_corrects_a_single_gnn_as_it_corrects_the_cascade():
    torch.manual_seed(2)
    policy = TwoGNNPolicy(PolicyConfig(n_types=3, layers=2, hidden=16))  # untrained: many bad pairs
    planner = SingleGNNPlanner(policy, {"model_id": "test"}, "goal_alone")
    corrected = 0
    for seed in range(20):
        scene, _ = _scene_and_features(seed=seed)
        state = TaskState.of(scene)
        d = planner.decide(scene, guard=True)
        obj, goal = scene.ids.index(d.object.id), scene.ids.index(d.goal.id) - scene.n_objects
        assert state.is_valid(obj, goal)
        corrected += d.corrected
    assert corrected > 0


def test_experiment_list_and_help(capsys):
    assert main(["experiment", "--list"]) == 0
    listed = capsys.readouterr().out
    for name in ("table1", "table2", "fig4", "table3", "ablations", "beyond"):
        assert name in listed
    with pytest.raises(SystemExit) as exit_info:
        main(["experiment", "--help"])
    assert exit_info.value.code == 0
    assert "--quick" in capsys.readouterr().out


def test_a_model_spec_trains_with_the_training_defaults_but_the_papers_four_types():
    spec = ModelSpec()
    paper_types = TrainConfig(policy=PolicyConfig(n_types=spec.types), data=DataConfig(max_types=spec.types))
    assert spec.train_config() == paper_types


COMMITTED = REPO / "docs" / "results" / "experiments"


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_the_definitions_still_spell_the_committed_results_rows(name):
    """The committed results were made by these definitions: the same rows, models, keys and paper
    values (shipped models' keys hold their model id, which changes when one is shipped anew)."""
    committed = json.loads((COMMITTED / name / "results.json").read_text())
    rows = committed["rows"]
    exp = experiment(name)
    assert [row["label"] for row in rows] == [row.label for row in exp.rows]
    for saved, row in zip(rows, exp.rows, strict=True):
        assert saved["evaluation"] == {k: v for k, v in asdict(row.eval).items() if k != "model"}
        assert saved["group"] == row.group
        assert saved["paper_replay"] == (list(row.paper_replay) if row.paper_replay else None)
        assert saved["paper_end_of_episode"] == (
            list(row.paper_end_of_episode) if row.paper_end_of_episode else None
        )
        if isinstance(row.eval.model, ModelSpec):
            assert saved["model_key"] == row.eval.model.key
            spec = asdict(row.eval.model)  # older results lack the fields added since, at their defaults
            assert saved["model"] == {field: spec[field] for field in saved["model"]}


def test_the_list_describes_every_experiment_in_its_order():
    assert list(DESCRIPTIONS) == list(EXPERIMENTS)


def test_eval_knows_every_scenario_the_experiments_evaluate(capsys):
    used = {row.eval.scenario for name in EXPERIMENTS for row in experiment(name).rows}
    with pytest.raises(SystemExit):
        main(["eval", "--help"])
    help_text = capsys.readouterr().out
    for name in used:
        assert f"  {name}  " in help_text.split("scenarios:")[1]
    with pytest.raises(SystemExit) as exit_info:
        main(["eval", "--scenario", "nosuch"])
    assert exit_info.value.code == 2
    refused = capsys.readouterr().err
    assert all(name in refused for name in used)


def test_eval_runs_a_harder_scenario_of_the_experiments(tmp_path, capsys):
    out = tmp_path / "drawn18.json"
    assert main(["eval", "--scenario", "drawn18", "--runs", "2", "--filtered", "--json", str(out)]) == 0
    (point,) = json.loads(out.read_text())["drawn18"]["points"]
    assert point["runs"] == 2 and point["x"] == 18
    assert "drawn18: 18 objects, 4 types, drawn independently" in capsys.readouterr().out
