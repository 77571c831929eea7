"""A tiny training run learns, and model files round-trip and refuse tampering."""

import json
import typing

import numpy as np
import pytest
import torch

from pickgraph.policy import checkpoint
from pickgraph.policy.checkpoint import ModelFileError
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.policy.planner import Planner
from pickgraph.policy.training import TrainConfig, decision_accuracy, node_bce, train
from pickgraph.policy.training_data import DataConfig, encode_steps, make_demonstrations


@pytest.fixture(scope="module")
def tiny_run():
    config = TrainConfig(
        policy=PolicyConfig(n_types=2, layers=2, hidden=32),
        data=DataConfig(demos=150, max_types=2, max_objects=6, max_stacks=3),
        epochs=12,
        min_epochs=12,
        batch_size=32,
        learning_rate=3e-3,
    )
    return config, *train(config)


def test_node_bce_is_the_mean_over_real_nodes_only():
    logits = torch.tensor([[0.0, 0.0, 50.0]])
    target = torch.tensor([[1.0, 0.0, 0.0]])
    mask = torch.tensor([[1.0, 1.0, 0.0]])
    assert torch.isclose(node_bce(logits, target, mask), torch.tensor(np.log(2.0), dtype=torch.float32))


def test_a_tiny_training_run_learns(tiny_run):
    config, policy, summary = tiny_run
    history = summary["history"]
    assert history[-1]["loss_obj"] < 0.7 * history[0]["loss_obj"]
    assert history[-1]["loss_goal"] < 0.7 * history[0]["loss_goal"]
    rng = np.random.default_rng(1234)
    held_out = encode_steps([s for d in make_demonstrations(config.data, 2, rng) for s in d], 2)
    torch.manual_seed(0)
    untrained = decision_accuracy(TwoGNNPolicy(config.policy), held_out, 2)
    trained = decision_accuracy(policy, held_out, 2)
    assert trained > 0.9 and trained > untrained + 0.15, (trained, untrained)


def test_save_and_load_round_trip(tiny_run, tmp_path):
    config, policy, _ = tiny_run
    path = checkpoint.save(tmp_path / "m", policy, {"train": config.model_dump()})
    assert path.suffix == ".safetensors" and path.with_suffix(".json").is_file()
    loaded = checkpoint.load(tmp_path / "m")
    card = json.loads(path.with_suffix(".json").read_text())
    assert loaded.model_id == card["model_id"] == f"pg-{card['sha256'][:12]}"
    assert card["config"] == config.policy.model_dump()
    x, mask = torch.randn(3, 7, 13), torch.ones(3, 7)
    assert torch.equal(loaded.policy.gnn_goal(x, mask), policy.gnn_goal(x, mask))
    planner = Planner.load(tmp_path / "m.safetensors")
    assert planner.model_id == loaded.model_id and planner.n_types == 2


def test_a_corrupted_weights_file_is_refused(tiny_run, tmp_path):
    _, policy, _ = tiny_run
    path = checkpoint.save(tmp_path / "m", policy, {})
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="sha256"):
        checkpoint.load(path)


def test_a_card_that_does_not_fit_the_weights_is_refused(tiny_run, tmp_path):
    _, policy, _ = tiny_run
    path = checkpoint.save(tmp_path / "m", policy, {})
    card_path = path.with_suffix(".json")
    card = json.loads(card_path.read_text())
    card["config"]["layers"] = 4
    card_path.write_text(json.dumps(card))
    with pytest.raises(ModelFileError, match="architecture"):
        checkpoint.load(path)


def test_missing_and_foreign_files_are_refused(tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        checkpoint.load(tmp_path / "absent")
    (tmp_path / "x.safetensors").write_bytes(b"\0" * 16)
    (tmp_path / "x.json").write_text("[1, 2]")
    with pytest.raises(ModelFileError, match="card"):
        checkpoint.load(tmp_path / "x")


@pytest.mark.parametrize("conv", typing.get_args(PolicyConfig.model_fields["conv"].annotation))
def test_every_convolution_is_permutation_equivariant_and_ignores_padding(conv):
    torch.manual_seed(0)
    net = TwoGNNPolicy(PolicyConfig(n_types=2, conv=conv, layers=2, hidden=16)).gnn_obj.eval()
    x = torch.randn(1, 5, 13)
    stacked = [[0.4, 0, 0.01], [0.4, 0, 0.03], [0.4, 0, 0.05], [0.5, 0, 0.01], [0.5, 0, 0.03]]
    x[0, :, -9:-6] = torch.tensor(stacked)  # two stacks: the stack convolution's neighbours
    mask = torch.ones(1, 5)
    perm = torch.tensor([3, 0, 4, 1, 2])
    out = net(x, mask)
    assert torch.allclose(net(x[:, perm], mask), out[:, perm], atol=1e-5)
    padded = torch.cat([x, torch.randn(1, 3, 13)], dim=1)
    assert torch.allclose(net(padded, torch.tensor([[1.0] * 5 + [0.0] * 3]))[:, :5], out, atol=1e-5)


def test_a_gat_planner_decides(tmp_path):
    torch.manual_seed(0)
    policy = TwoGNNPolicy(PolicyConfig(n_types=3, conv="gat", layers=2, hidden=16))
    path = checkpoint.save(tmp_path / "gat", policy, {})
    planner = Planner.load(path)
    from tests.helpers import stacks

    d = planner.decide(stacks([[0, 1]], [[1], [0]]))
    assert d.status == "ok" and (d.object.id, d.goal.id) == ("o1", "g0")  # the guard keeps it valid


def test_good_targets_mark_the_good_moves_only():
    """``targets="good"``: the objects and goals of good moves, and for the expert's object only
    the goals that keep the task finishable; the paper's targets mark every open goal of its type."""
    from pickgraph.policy.generator import Step, TaskSpec, demonstrate, sample_task
    from pickgraph.policy.search import Feasibility
    from pickgraph.policy.training_data import encode_steps

    spec = TaskSpec(types=(2, 2), objects=(6, 6), region="anywhere")
    rng = np.random.default_rng(0)
    for _ in range(200):  # the first demonstrated state where the expert's cube has a bad goal too
        steps = demonstrate(sample_task(spec, rng), rng)
        search = Feasibility(steps[0].state.layout)

        def goals(moves: list[tuple[int, int]], obj: int) -> set[int]:
            return {g for o, g in moves if o == obj}

        found = [
            s
            for s in steps
            if goals(s.state.moves(), s.object) != goals(search.good_moves(s.state), s.object)
        ]
        if found:
            step: Step = found[0]
            break
    else:
        pytest.fail("no state with a valid move into a deadlock")
    state, n_o = step.state, step.scene.n_objects
    good = search.good_moves(state)
    paper, mine = encode_steps([step], 4, "paper"), encode_steps([step], 4, "good")
    goals_of = lambda y: {int(i) - n_o for i in y[0].nonzero() if i >= n_o}  # noqa: E731
    assert goals_of(paper.y_goal) == {g for o, g in state.moves() if o == step.object}
    assert goals_of(mine.y_goal) == {g for o, g in good if o == step.object}
    assert goals_of(mine.y_goal) < goals_of(paper.y_goal)
    assert {int(i) for i in mine.y_obj[0].nonzero() if i < n_o} == {o for o, _ in good}


def _demonstrated(n_types: int = 4, objects: int = 10, seed: int = 0):
    from pickgraph.policy.generator import TaskSpec, demonstrate, sample_task

    spec = TaskSpec(
        type_slots=n_types, types=(n_types, n_types), objects=(objects, objects), region="anywhere"
    )
    rng = np.random.default_rng(seed)
    return [s for _ in range(5) for s in demonstrate(sample_task(spec, rng), rng)]


def test_expert_targets_mark_the_experts_goal_alone():
    steps = _demonstrated()
    data = encode_steps(steps, 4, "expert")
    for k, step in enumerate(steps):
        n_o = step.scene.n_objects
        assert set(data.y_goal[k].nonzero().flatten().tolist()) == {step.object, n_o + step.goal}
        assert set(data.y_obj[k].nonzero().flatten().tolist()) == {step.object, n_o + step.goal}


def test_other_choices_mark_every_other_reachable_object_with_its_open_goals_of_its_type():
    from pickgraph.policy.features import reachable_column
    from pickgraph.policy.training_data import other_choices

    steps = _demonstrated()
    graphs = other_choices(steps, encode_steps(steps, 4), 4)
    column = reachable_column(4)
    expected = []
    for step in steps:
        reachable, _ = step.state.reachability()
        for obj in (o for o, r in enumerate(reachable) if r and o != step.object):
            same = {
                g
                for g in step.state.open_goals()
                if step.state.layout.goal_types[g] == step.state.layout.object_types[obj]
            }
            expected.append((step.scene.n_objects, obj, same))
    assert len(graphs) == len(expected) > len(steps) // 2
    for k, (n_o, obj, goals) in enumerate(expected):
        marked = graphs.x[k, :n_o, column].nonzero().flatten().tolist()
        assert marked == [obj]  # the only reachable object in GNN_goal's input
        assert set(graphs.y[k].nonzero().flatten().tolist()) == {obj, *(n_o + g for g in goals)}
        assert goals  # a reachable object has an open goal of its type


def test_other_choices_with_good_targets_mark_each_objects_good_goals():
    from pickgraph.policy.features import reachable_column
    from pickgraph.policy.search import Feasibility
    from pickgraph.policy.training_data import other_choices

    steps = _demonstrated()
    graphs = other_choices(steps, encode_steps(steps, 4, "good"), 4, "good")
    column = reachable_column(4)
    expected = []
    for step in steps:
        good = Feasibility(step.state.layout).good_moves(step.state)
        for obj in sorted({o for o, _ in good} - {step.object}):
            expected.append((step.scene.n_objects, obj, {g for o, g in good if o == obj}))
    paper = sum(r and o != s.object for s in steps for o, r in enumerate(s.state.reachability()[0]))
    assert len(graphs) == len(expected) and 0 < len(expected) < paper  # some objects had no good move
    for k, (n_o, obj, goals) in enumerate(expected):
        assert graphs.x[k, :n_o, column].nonzero().flatten().tolist() == [obj]
        assert set(graphs.y[k].nonzero().flatten().tolist()) == {obj, *(n_o + g for g in goals)}


def test_trap_weight_weighs_the_nodes_of_valid_moves_into_a_deadlock():
    from pickgraph.policy.search import Feasibility
    from pickgraph.policy.training_data import other_choices

    steps = _demonstrated(objects=12)
    plain, weighed = encode_steps(steps, 4, "good"), encode_steps(steps, 4, "good", trap_weight=5.0)
    assert torch.equal(plain.w_obj, torch.ones_like(plain.w_obj))
    seen_obj = seen_goal = 0
    for k, step in enumerate(steps):
        n_o, good = step.scene.n_objects, Feasibility(step.state.layout).good_moves(step.state)
        valid = step.state.moves()
        bad_objects = {o for o, _ in valid} - {o for o, _ in good}
        bad_goals = {g for _, g in valid} - {g for _, g in good}
        heavy = set((weighed.w_obj[k] == 5.0).nonzero().flatten().tolist())
        assert heavy == bad_objects | {n_o + g for g in bad_goals}
        assert not heavy & set(weighed.y_obj[k].nonzero().flatten().tolist())  # never a target
        mine = {g for o, g in valid if o == step.object} - {g for o, g in good if o == step.object}
        assert set((weighed.w_goal[k] == 5.0).nonzero().flatten().tolist()) == {n_o + g for g in mine}
        seen_obj, seen_goal = seen_obj + bool(heavy), seen_goal + bool(mine)
    assert seen_obj and seen_goal  # the demonstrations have traps of both kinds
    steps = _demonstrated(n_types=2, objects=12, seed=1)  # one with another cube's trap (rare)
    others = other_choices(steps, encode_steps(steps, 2, "good"), 2, "good", trap_weight=5.0)
    assert (others.weight == 5.0).any() and not (others.weight[others.y > 0] == 5.0).any()
    loss = node_bce(torch.zeros(1, 3), torch.zeros(1, 3), torch.ones(1, 3), torch.tensor([[1.0, 1.0, 4.0]]))
    assert torch.isclose(loss, torch.tensor(2 * np.log(2.0), dtype=torch.float32))


def test_training_gnn_goal_alone_leaves_gnn_obj_as_it_was(tmp_path):
    config = TrainConfig(
        policy=PolicyConfig(n_types=2, layers=2, hidden=16),
        data=DataConfig(demos=20, max_types=2, max_objects=5, max_stacks=2),
        epochs=2,
        min_epochs=0,
    )
    start, _ = train(config)
    init = checkpoint.save(tmp_path / "start", start, {"train": config.model_dump()})
    goal_only = config.model_copy(
        update={"init": str(init), "networks": "goal", "goal_choices": "every", "seed": 1}
    )
    tuned, summary = train(goal_only)
    assert summary["goal_graphs"] > summary["train_states"]
    for name, value in start.gnn_obj.state_dict().items():
        assert torch.equal(value, tuned.gnn_obj.state_dict()[name]), name
    assert all(np.isnan(h["loss_obj"]) and np.isfinite(h["loss_goal"]) for h in summary["history"])


def test_keep_last_writes_the_last_epoch_and_best_keeps_a_better_start(tiny_run, tmp_path):
    config, policy, _ = tiny_run
    init = checkpoint.save(tmp_path / "start", policy, {"train": config.model_dump()})
    ruinous = config.model_copy(
        update={"init": str(init), "epochs": 1, "min_epochs": 0, "learning_rate": 1.0}
    )
    kept, summary = train(ruinous)
    last, last_summary = train(ruinous.model_copy(update={"keep": "last"}))
    start = policy.state_dict()
    assert summary["best_epoch"] == 0 and all(torch.equal(v, start[k]) for k, v in kept.state_dict().items())
    assert (
        last_summary["best_epoch"] == 1
        and last_summary["validation_accuracy"] < summary["validation_accuracy"]
    )
    assert not all(torch.equal(v, start[k]) for k, v in last.state_dict().items())


def test_the_listwise_loss_ranks_the_candidates_against_the_right_ones():
    from pickgraph.policy.training import listwise_ce

    logits = torch.tensor([[0.0, 0.0, 0.0, 9.0], [1.0, 2.0, 3.0, 4.0]])
    target = torch.tensor([[1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
    candidates = torch.tensor([[1.0, 1.0, 1.0, 0.0], [1.0, 1.0, 1.0, 0.0]])
    # row 0: one right candidate of three at equal logits (the fourth node is no candidate);
    # row 1: no right candidate, left out
    assert torch.isclose(
        listwise_ce(logits, target, candidates), torch.tensor(np.log(3.0), dtype=torch.float32)
    )
    target[0, 1] = 1.0  # two right of three: the softmax's mass on them is 2/3
    assert torch.isclose(
        listwise_ce(logits, target, candidates), torch.tensor(np.log(3.0), dtype=torch.float32)
    )
    logits[0, 0] = 20.0  # all the mass on one right candidate: half the target's spread is missed
    assert torch.isclose(listwise_ce(logits, target, candidates), torch.tensor(10.0), atol=1e-3)


def test_incoherent_training_options_are_refused():
    with pytest.raises(ValueError, match="goal_choices"):
        TrainConfig(targets="expert", goal_choices="every")
    with pytest.raises(ValueError, match="init"):
        TrainConfig(networks="goal")
    with pytest.raises(ValueError, match="trap_weight"):
        TrainConfig(trap_weight=3.0)  # the paper's targets mark the traps' goals as right


def test_visits_follow_the_models_own_moves_and_label_good_ones(tiny_run, tmp_path):
    """DAgger's data: the states the model's raw moves reach, each labelled with a good move (the
    model's own where it is good), ending where the task can no longer be finished."""
    from pickgraph.policy.evaluation import move_indices
    from pickgraph.policy.generator import TaskSpec, sample_task
    from pickgraph.policy.search import Feasibility
    from pickgraph.policy.training_data import visited_steps

    _, policy, _ = tiny_run
    path = checkpoint.save(tmp_path / "m", policy, {})
    rng = np.random.default_rng(5)
    tasks = [sample_task(TaskSpec(type_slots=2, types=(2, 2), objects=(8, 8)), rng) for _ in range(40)]
    visits = visited_steps(str(path), tasks, rng)
    planner = Planner.load(path, guard=False)
    own = relabelled = 0
    for visit in visits:
        search = Feasibility(visit[0].state.layout)
        for step, after in zip(visit, [*visit[1:], None], strict=True):
            assert (step.object, step.goal) in search.good_moves(step.state)
            d = planner.decide(step.scene)
            move = move_indices(step.scene, d.object.id, d.goal.id)
            own += move == (step.object, step.goal)
            relabelled += move != (step.object, step.goal)
            if after is not None:  # the next state is the model's move applied, good or not
                assert after.state == step.state.apply(*move)
    assert own > 0 and relabelled > 0, (own, relabelled)  # both kinds of label occur
    with pytest.raises(ValueError, match="validation_objects"):
        DataConfig(visits=str(path))


def test_average_is_the_mean_of_every_weight_and_refuses_mixed_architectures(tmp_path):
    from pickgraph.cli import main
    from pickgraph.policy.network import average

    torch.manual_seed(0)
    config = PolicyConfig(n_types=2, conv="stack", layers=2, hidden=8)
    a, b = TwoGNNPolicy(config), TwoGNNPolicy(config)
    mean = average([a, b])
    for name, weight in mean.state_dict().items():
        assert torch.allclose(weight, (a.state_dict()[name] + b.state_dict()[name]) / 2)
    with pytest.raises(ValueError, match="architectures"):
        average([a, TwoGNNPolicy(config.model_copy(update={"conv": "sage"}))])
    paths = [checkpoint.save(tmp_path / name, p, {}) for name, p in (("a", a), ("b", b))]
    assert main(["average", "--out", str(tmp_path / "mean"), *map(str, paths)]) == 0
    loaded = checkpoint.load(tmp_path / "mean")
    assert loaded.card["averaged"][0]["model_id"] == checkpoint.load(paths[0]).model_id
    assert torch.equal(
        loaded.policy.state_dict()["gnn_obj.readout.bias"], mean.state_dict()["gnn_obj.readout.bias"]
    )


def test_min_objects_bounds_the_demonstrations_from_below():
    data = DataConfig(demos=40, max_types=2, min_objects=5, max_objects=7, max_stacks=2)
    sizes = {len(d[0].scene.objects) for d in make_demonstrations(data, 2, np.random.default_rng(3))}
    assert sizes <= {5, 6, 7} and len(sizes) > 1, sizes
    with pytest.raises(ValueError, match="min_objects"):
        DataConfig(min_objects=13, max_objects=12)


def test_fresh_draws_new_training_tasks_every_epoch_and_keeps_the_validation(monkeypatch):
    from pickgraph.policy import training

    drawn: list[list[tuple]] = []
    scored: list[list[tuple]] = []
    real_draw, real_score = training.make_demonstrations, training.raw_completion

    def recording_draw(config, type_slots, rng):  # type: ignore[no-untyped-def]
        demos = real_draw(config, type_slots, rng)
        drawn.append([tuple(e.position) for d in demos for e in d[0].scene.objects])
        return demos

    def recording_score(policy, tasks):  # type: ignore[no-untyped-def]
        scored.append([tuple(e.position) for t in tasks for e in t.objects])
        return real_score(policy, tasks)

    monkeypatch.setattr(training, "make_demonstrations", recording_draw)
    monkeypatch.setattr(training, "raw_completion", recording_score)
    data = DataConfig(demos=8, max_types=2, max_objects=5, max_stacks=2, validation_objects=4, fresh=True)
    config = TrainConfig(
        policy=PolicyConfig(n_types=2, layers=2, hidden=16), data=data, epochs=3, min_epochs=0, select="done"
    )
    train(config)
    assert len(drawn) == 3 and drawn[0] != drawn[1] != drawn[2] != drawn[0]
    assert len(scored) == 3 and scored[0] == scored[1] == scored[2]
    drawn.clear()
    train(config.model_copy(update={"data": data.model_copy(update={"fresh": False})}))
    assert len(drawn) == 1
    with pytest.raises(ValueError, match="fresh needs validation_objects"):
        DataConfig(fresh=True)


def test_train_config_states_its_defaults_for_others_to_derive_from():
    assert TrainConfig.default("epochs") == TrainConfig.model_fields["epochs"].default == 200
    assert TrainConfig.default("policy.layers") == PolicyConfig().layers
    assert TrainConfig.default("data.demos") == DataConfig().demos
    with pytest.raises(AttributeError):
        TrainConfig.default("policy.depth")
