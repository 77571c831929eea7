"""The ``stack`` and ``relational`` convolutions (past the paper): messages from the cubes under and
over a node and from its counterparts, warm starts from narrower policies, and choosing epochs by
good moves or completed tasks."""

import typing

import numpy as np
import pytest
import torch

from pickgraph.policy import checkpoint
from pickgraph.policy.convolutions import CONVOLUTIONS, ConvolutionName, PaperConvolution, widenings
from pickgraph.policy.features import POSITION, encode, mark_chosen, reachable_column
from pickgraph.policy.generator import demonstrate
from pickgraph.policy.layers import (
    DenseStackConv,
    counterpart_max,
    counterparts,
    movable_counterparts,
    peers,
    stack_profile,
    type_groups,
    vertical_neighbours,
)
from pickgraph.policy.network import ADDED, PolicyConfig, TwoGNNPolicy, initial_weights
from pickgraph.policy.planner import Planner
from pickgraph.policy.rules import TaskState
from pickgraph.policy.scenarios import TEST, pyramid_goals, sample_task, stack_sites
from pickgraph.policy.scene import Scene
from pickgraph.policy.search import Feasibility
from pickgraph.policy.training import TrainConfig, decision_accuracy, raw_completion, train
from pickgraph.policy.training_data import DataConfig, encode_steps, good_pairs
from pickgraph.proto.world import CUBE_EDGE_M
from tests.helpers import stacks


def _kernel(scene: Scene) -> np.ndarray:
    x = torch.from_numpy(encode(scene, TaskState.of(scene), 5))[None]
    return vertical_neighbours(x[..., POSITION], torch.ones(1, len(scene)), CUBE_EDGE_M)[0].numpy()


def test_the_kernel_finds_the_cubes_the_stacking_rule_finds():
    rng = np.random.default_rng(0)
    scenes = [sample_task(TEST, rng, 18) for _ in range(20)]
    site = stack_sites(2, TEST, rng)
    scenes.append(Scene(scenes[0].objects, tuple(pyramid_goals(0, site[0]))))
    for scene in scenes:
        near = _kernel(scene) > 0.3
        on_objects, on_goals = scene.rests_on()
        n_o = scene.n_objects
        assert (near[:n_o, :n_o] == on_objects).all() and (near[n_o:, n_o:] == on_goals).all()
        assert not near[:n_o, n_o:].any() and not near[n_o:, :n_o].any()


def test_the_profile_reads_a_stack_cube_by_cube_under_and_over():
    scene = stacks([[0, 1, 2, 1]], [[2, 0, 1]])  # bottom first
    x = torch.from_numpy(encode(scene, TaskState.of(scene), 3))[None]
    mask = torch.ones(1, len(scene))
    columns = torch.cat([x[..., :6], x[..., -1:]], dim=-1)
    profile = stack_profile(vertical_neighbours(x[..., POSITION], mask, CUBE_EDGE_M), columns)[0]
    width = columns.shape[-1]

    def level(node: int, depth: int, under: bool) -> np.ndarray:
        start = (2 * (depth - 1) + (0 if under else 1)) * width
        return profile[node, start : start + width].numpy()

    top, goal_bottom = 3, 4
    for depth, below in ((1, 2), (2, 1), (3, 0)):  # the top frees o2, then o1, then o0
        assert np.allclose(level(top, depth, under=True), columns[0, below].numpy(), atol=1e-3)
    assert np.allclose(level(top, 4, under=True), 0, atol=1e-3)
    assert np.allclose(level(top, 1, under=False), 0, atol=1e-3)
    for depth, above in ((1, 5), (2, 6)):  # the open goal asks for g1's type, then g2's
        assert np.allclose(level(goal_bottom, depth, under=False), columns[0, above].numpy(), atol=1e-3)
    assert np.allclose(level(goal_bottom, 3, under=False), 0, atol=1e-3)


def test_stack_messages_come_from_the_cubes_under_and_over_only():
    torch.manual_seed(0)
    conv = DenseStackConv(4, 3)
    for weight in conv.sage.parameters():  # leave the under and over terms alone
        torch.nn.init.zeros_(weight)
    scene = stacks([[0, 0, 0], [0]], [])  # o0 < o1 < o2, and o3 alone
    x = torch.from_numpy(encode(scene, TaskState.of(scene), 1))[None]
    under = vertical_neighbours(x[..., POSITION], torch.ones(1, 4), CUBE_EDGE_M)
    h = torch.randn(1, 4, 4)
    out = conv(h, torch.ones(1, 4), under)
    # o2 hears o1 under it, o0 two edges under faintly, and nothing over it
    assert under[0, 2, 1] > 0.99 and under[0, 2, 0] < 0.005 and under[0, :, 2].sum() < 0.005
    expected_top = under[0, 2, 1] * conv.under(h[0, 1]) + under[0, 2, 0] * conv.under(h[0, 0])
    assert torch.allclose(out[0, 2], expected_top, atol=1e-5)
    changed = h.clone()
    changed[0, 3] += 1.0  # the lone cube: no stacked cube hears it
    assert torch.allclose(conv(changed, torch.ones(1, 4), under)[0, :3], out[0, :3], atol=1e-6)
    changed[0, 1] += 1.0  # the middle cube: the top and the bottom hear it
    after = conv(changed, torch.ones(1, 4), under)[0]
    assert not torch.allclose(after[0], out[0, 0]) and not torch.allclose(after[2], out[0, 2])


def test_counterparts_are_the_nodes_of_the_same_type_and_the_other_kind():
    scene = stacks([[0, 1], [1]], [[1, 0], [1]])  # objects o0:0 o1:1 o2:1, goals g0:1 g1:0 g2:1
    x = torch.from_numpy(encode(scene, TaskState.of(scene), 2))[None]
    pairs = counterparts(x[..., :2], x[..., 2:4], torch.ones(1, 6))[0]
    o0, o1, o2, g0, g1, g2 = range(6)
    assert torch.equal(pairs[o0], torch.eye(6)[g1])  # its one goal of type 0
    assert torch.allclose(pairs[o1], (torch.eye(6)[g0] + torch.eye(6)[g2]) / 2)
    assert torch.allclose(pairs[g2], (torch.eye(6)[o1] + torch.eye(6)[o2]) / 2)
    like = peers(x[..., :2], x[..., 2:4], torch.ones(1, 6))[0]
    assert torch.equal(like[o0], torch.zeros(6))  # the only object of type 0
    assert torch.equal(like[o1], torch.eye(6)[o2]) and torch.equal(like[g0], torch.eye(6)[g2])


def test_movable_counterparts_are_the_reachable_nodes_of_the_same_type_and_the_other_kind():
    scene = stacks([[0, 1], [1]], [[1, 0], [1]])  # objects o0:0 o1:1 o2:1, goals g0:1 g1:0 g2:1
    state = TaskState.of(scene)
    x = torch.from_numpy(encode(scene, state, 2))[None]
    reach = x[..., reachable_column(2)]
    movable = movable_counterparts(x[..., :2], x[..., 2:4], reach, torch.ones(1, 6))[0]
    o0, o1, o2, g0, g1, g2 = range(6)
    # o0 is under o1 and g1 over g0: reachable are o1, o2 (type 1) and g0, g2 (open, type 1)
    assert reach[0].tolist() == [0, 1, 1, 1, 0, 1]
    assert torch.allclose(movable[o1], (torch.eye(6)[g0] + torch.eye(6)[g2]) / 2)
    assert torch.allclose(movable[g0], (torch.eye(6)[o1] + torch.eye(6)[o2]) / 2)
    assert torch.equal(movable[o0], torch.zeros(6)) and torch.equal(movable[g1], torch.zeros(6))
    chosen = torch.from_numpy(mark_chosen(encode(scene, state, 2), 3, o2, 2))[None]  # GNN_goal's input
    reach = chosen[..., reachable_column(2)]
    movable = movable_counterparts(chosen[..., :2], chosen[..., 2:4], reach, torch.ones(1, 6))[0]
    assert torch.equal(movable[g0], torch.eye(6)[o2]) and torch.equal(movable[g2], torch.eye(6)[o2])


def test_the_extremal_message_is_the_largest_of_a_nodes_counterparts():
    scene = stacks([[0, 1], [1]], [[1, 0], [1]])  # objects o0:0 o1:1 o2:1, goals g0:1 g1:0 g2:1
    x = torch.from_numpy(encode(scene, TaskState.of(scene), 2))[None]
    groups = type_groups(x[..., :2], x[..., 2:4])
    h = torch.tensor([[[1.0, -5.0], [2.0, 0.0], [3.0, 1.0], [4.0, -1.0], [5.0, 2.0], [6.0, -3.0]]])
    top = counterpart_max(h, *groups)[0]
    o0, o1, _, _, g1, g2 = range(6)
    assert torch.equal(top[o0], h[0, g1])  # its one goal
    assert torch.equal(top[o1], torch.tensor([6.0, -1.0]))  # channel-wise over g0 and g2
    assert torch.equal(top[g2], torch.tensor([3.0, 1.0]))  # over o1 and o2
    lone = stacks([[0]], [[1]])  # no goal of the object's type: nothing, not -inf
    x = torch.from_numpy(encode(lone, TaskState.of(lone), 2))[None]
    groups = type_groups(x[..., :2], x[..., 2:4])
    assert torch.equal(counterpart_max(-torch.ones(1, 2, 3), *groups), torch.zeros(1, 2, 3))


def test_the_convolution_types_name_the_registry_and_widenings_follow_its_chain():
    assert typing.get_args(ConvolutionName) == tuple(CONVOLUTIONS)
    assert typing.get_args(PaperConvolution) == tuple(n for n, c in CONVOLUTIONS.items() if c.paper)
    assert typing.get_args(PolicyConfig.model_fields["conv"].annotation) == tuple(CONVOLUTIONS)
    assert all(c.widens is None or c.widens in CONVOLUTIONS for c in CONVOLUTIONS.values())
    assert widenings("relational") == ("matching", "extremal", "moves", "sequence")
    assert widenings("moves") == ("sequence",) and widenings("gat") == ()


@pytest.mark.parametrize(
    ("narrow", "wide"),
    [
        ("sage", "stack"),
        ("sage", "relational"),
        ("stack", "relational"),
        ("relational", "extremal"),
        ("relational", "moves"),
        ("relational", "sequence"),
        ("relational", "matching"),
        ("moves", "sequence"),
        ("relational", "relational+2"),  # two identity layers deeper
        ("sage", "stack+1"),
    ],
)
def test_a_wider_or_deeper_policy_starts_from_a_narrower_ones_decisions(narrow, wide, tmp_path):
    torch.manual_seed(0)
    start = TwoGNNPolicy(PolicyConfig(n_types=3, conv=narrow, layers=2, hidden=16)).eval()
    for name, weight in start.named_parameters():  # a trained stack policy's under/over are not zero
        if any(part in name for part in (".under.", ".over.", ".counterparts.")):
            torch.nn.init.normal_(weight)
    conv, _, deeper = wide.partition("+")
    config = PolicyConfig(n_types=3, conv=conv, layers=2 + int(deeper or 0), hidden=16)
    policy = TwoGNNPolicy(config)
    policy.load_state_dict(initial_weights(start, config))
    scene = stacks([[0, 1], [2]], [[1, 0], [2]])
    x = torch.from_numpy(encode(scene, TaskState.of(scene), 3))[None]
    mask = torch.ones(1, len(scene))
    assert torch.allclose(policy.gnn_goal(x, mask), start.gnn_goal(x, mask), atol=1e-5)
    with pytest.raises(ValueError, match="architecture"):
        initial_weights(start, config.model_copy(update={"hidden": 8}))
    with pytest.raises(ValueError, match="architecture"):
        initial_weights(policy.eval(), start.config)  # no narrowing
    planner = Planner.load(checkpoint.save(tmp_path / "stack", policy, {}))
    d = planner.decide(stacks([[0, 1]], [[1], [0]]))
    assert d.status == "ok" and (d.object.id, d.goal.id) == ("o1", "g0")


class _Replaying(torch.nn.Module):
    """A stand-in policy whose logits are a fixed tensor per network (the targets it replays)."""

    def __init__(self, obj: torch.Tensor, goal: torch.Tensor):
        super().__init__()
        self.gnn_obj = lambda x, mask: obj
        self.gnn_goal = lambda x, mask: goal


def test_select_good_scores_a_move_into_a_deadlock_as_wrong():
    rng = np.random.default_rng(3)
    steps = [s for _ in range(30) for s in demonstrate(sample_task(TEST, rng, 10), rng)]
    data = encode_steps(steps, 5, "expert")  # the expert's object and goal alone
    good = good_pairs(steps, data.x_obj.shape[1])
    for k, step in enumerate(steps):
        pairs = {(o, g - step.scene.n_objects) for o, g in good[k].nonzero().tolist()}
        assert pairs == set(Feasibility(step.state.layout).good_moves(step.state))
    expert = _Replaying(data.y_obj, data.y_goal)
    assert decision_accuracy(expert, data, 5, good) == 1.0  # the expert takes good moves only
    # The same objects, each sent to its first valid goal: valid always, good not always.
    first = torch.full_like(data.y_goal, -1.0)
    for k, step in enumerate(steps):
        goals = [g for o, g in step.state.moves() if o == step.object]
        first[k, step.scene.n_objects + goals[0]] = 1.0
    naive = _Replaying(data.y_obj, first)
    assert decision_accuracy(naive, data, 5) == 1.0
    assert decision_accuracy(naive, data, 5, good) < 1.0


def test_raw_completion_counts_the_tasks_the_raw_policy_finishes():
    from pickgraph.policy.evaluation import play
    from pickgraph.policy.planner import Planner

    rng = np.random.default_rng(4)
    tasks = [sample_task(TEST, rng, 6) for _ in range(30)]
    torch.manual_seed(0)
    policy = TwoGNNPolicy(PolicyConfig(n_types=5, conv="stack", layers=2, hidden=16))
    done = play(Planner(policy, {"model_id": "x", "config": {}}, guard=False), tasks, guard=False).completed
    assert raw_completion(policy, tasks) == sum(done) / 30 < 1.0  # an untrained policy fails some


def test_select_done_keeps_the_epoch_that_completes_the_most_validation_tasks():
    config = TrainConfig(
        policy=PolicyConfig(n_types=2, conv="stack", layers=2, hidden=16),
        data=DataConfig(demos=60, max_types=2, max_objects=6, max_stacks=3, validation_objects=6),
        targets="good",
        select="done",
        epochs=4,
        min_epochs=4,
        batch_size=32,
        learning_rate=3e-3,
    )
    _, summary = train(config)
    scores = [e["validation_accuracy"] for e in summary["history"]]
    assert summary["validation_accuracy"] == max(scores)
    assert all(0.0 <= s <= 1.001 for s in scores)
    # the integer part is the completed share of 6 validation tasks, the rest a tie-break below 0.001
    assert all(abs(s * 6 - round(s * 6)) < 0.01 for s in scores)
    with pytest.raises(ValueError):
        TrainConfig(select="best")  # type: ignore[arg-type]


@pytest.mark.parametrize("conv", [name for name, c in CONVOLUTIONS.items() if c.relations])
def test_the_numpy_inference_of_a_stack_network_equals_torch(conv):
    from pickgraph.policy.inference import inference, torch_forward

    torch.manual_seed(0)
    net = TwoGNNPolicy(PolicyConfig(n_types=4, conv=conv, layers=3, hidden=16)).gnn_obj.eval()
    for name, weight in net.named_parameters():  # make the relations matter as much as the rest
        if any(part in name for part in ADDED):
            torch.nn.init.normal_(weight)
    rng = np.random.default_rng(0)
    scenes = [sample_task(TEST, rng, n) for n in (18, 18, 7)]
    size = max(len(s) for s in scenes)
    x = np.zeros((4, size, 17), np.float32)
    mask = np.zeros((4, size), np.float32)
    for k, scene in enumerate(scenes):
        x[k, : len(scene)] = encode(scene, TaskState.of(scene), 4)
        mask[k, : len(scene)] = 1.0
    x[3, 0], mask[3, 0] = x[2, 0], 1.0  # a graph of one node: no neighbour
    expected = torch_forward(net)(x, mask)
    assert inference(net).__qualname__.startswith("numpy_stack")
    assert np.allclose(inference(net)(x, mask) * mask, expected * mask, atol=1e-4)
    assert np.allclose(inference(net)(x[:1], mask[:1]), expected[:1], atol=1e-4)


def test_moves_left_is_how_far_off_a_deadlock_is():
    from benchmarks.decision_errors import moves_left

    assert moves_left(TaskState.of(stacks([[0, 1]], [[1], [0]]))) == 2  # finishable: every move
    assert moves_left(TaskState.of(stacks([[0, 1]], [[0, 1]]))) == 0  # o0 is under o1, g1 over g0
    assert moves_left(TaskState.of(stacks([[0, 1], [2]], [[0, 1], [2]]))) == 1  # o2, then stuck
