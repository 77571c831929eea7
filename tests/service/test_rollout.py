"""Model roll-out over zenoh: ``pickgraph rollout`` and the ``model`` endpoint of each instance:
per-instance keys only, the compatibility check, the canary, rollback and the model store."""

from __future__ import annotations

import json
import shutil
import stat
import threading
import time
from pathlib import Path

import pytest
import torch
import zenoh

from pickgraph.cli import main
from pickgraph.clients.client import PickgraphClient, PickgraphError
from pickgraph.policy import checkpoint
from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy
from pickgraph.proto import messages as m
from pickgraph.proto.frames import FrameWriter
from pickgraph.proto.transport import FRAMES_ENCODING
from tests.helpers import REPO, endpoint, example_scene, free_port, unique_fleet

TYPES8 = REPO / "pickgraph" / "models" / "types8"
DEFAULT_ID = "pg-fc580c301754"


@pytest.fixture(scope="module")
def nudged_default(tmp_path_factory) -> tuple[Path, str]:
    """The default model with one weight moved by 1e-6: a new model id, the same decisions."""
    model = checkpoint.load(None)
    with torch.no_grad():
        next(model.policy.parameters()).view(-1)[0] += 1e-6
    stem = tmp_path_factory.mktemp("nudged") / "nudged"
    checkpoint.save(stem, model.policy, {"note": "the default, one weight nudged (roll-out tests)"})
    return stem, json.loads(stem.with_suffix(".json").read_text())["model_id"]


@pytest.fixture(scope="module")
def untrained(tmp_path_factory) -> tuple[Path, str]:
    """A 5-type model that fits the fleet but has learnt nothing: the canary must stop it."""
    torch.manual_seed(3)
    stem = tmp_path_factory.mktemp("untrained") / "untrained"
    checkpoint.save(stem, TwoGNNPolicy(PolicyConfig(n_types=5)), {"note": "untrained (roll-out tests)"})
    return stem, json.loads(stem.with_suffix(".json").read_text())["model_id"]


@pytest.fixture
def fleet(service_factory):
    """Two instances of one fleet that take models; the second connects to the first."""
    name, first_port = unique_fleet(), free_port()
    a = service_factory(fleet=name, instance="a", listen=(endpoint(first_port),), accept_models=True)
    b = service_factory(
        fleet=name, instance="b", listen=(endpoint(free_port()),), connect=(endpoint(first_port),),
        accept_models=True,
    )  # fmt: skip
    with PickgraphClient(fleet=name, connect=[endpoint(first_port)]) as watcher:  # the fleet has formed
        give_up = time.monotonic() + 10
        while watcher.discover() != ["a", "b"] and time.monotonic() < give_up:
            time.sleep(0.05)
    return name, endpoint(first_port), (a, b)


def _connection(name: str, where: str) -> list[str]:
    return ["--fleet", name, "--connect", where]


def test_a_rolling_update_passes_the_canary_and_reaches_every_instance_while_answering(
    fleet, nudged_default, capsys
):
    name, where, services = fleet
    stem, new_id = nudged_default
    assert {s.planner.model_id for s in services} == {DEFAULT_ID}
    failures: list[Exception] = []
    answered = 0
    deciding, stop = threading.Event(), threading.Event()

    def keep_deciding() -> None:
        nonlocal answered
        with PickgraphClient(fleet=name, connect=[where], timeout=5.0) as client:
            while not stop.is_set():
                try:
                    client.decide(example_scene(), scores=False)
                    answered += 1
                    deciding.set()
                except PickgraphError as exc:
                    failures.append(exc)

    worker = threading.Thread(target=keep_deciding)
    worker.start()
    try:
        assert deciding.wait(10)
        before = answered
        assert (
            main(["rollout", "--model", str(stem), "--to", "a", "--to", "b", *_connection(name, where)]) == 0
        )
        time.sleep(0.2)  # and it goes on answering on the new model
    finally:
        stop.set()
        worker.join(10)
    out = capsys.readouterr().out
    assert "canary a: 48 probes: same decision on 48" in out, out
    assert f"a: {DEFAULT_ID} -> {new_id}" in out and f"b: {DEFAULT_ID} -> {new_id}" in out
    assert {s.planner.model_id for s in services} == {new_id}
    assert answered > before and failures == []


def test_the_canary_stops_a_worse_model_and_rolls_it_back(fleet, untrained, capsys):
    name, where, services = fleet
    stem, _ = untrained
    assert main(["rollout", "--model", str(stem), "--to", "a", "--to", "b", *_connection(name, where)]) == 1
    err = capsys.readouterr().err
    assert "canary a: 48 probes" in err and f"canary a failed: rolled back to {DEFAULT_ID}" in err, err
    assert "0 of 2 instances updated" in err
    assert {s.planner.model_id for s in services} == {DEFAULT_ID}


def test_a_model_of_other_types_is_refused_before_the_swap(fleet, capsys):
    name, where, services = fleet
    assert main(["rollout", "--model", str(TYPES8), "--no-canary", *_connection(name, where)]) == 1
    err = capsys.readouterr().err
    assert "error incompatible_model" in err and "8 types" in err and "serves 5" in err, err
    assert {s.planner.model_id for s in services} == {DEFAULT_ID}


def test_a_corrupted_model_is_refused_and_the_old_one_kept(fleet, tmp_path, capsys):
    name, where, services = fleet
    for suffix in (".safetensors", ".json"):
        shutil.copy(TYPES8.with_suffix(suffix), (tmp_path / "bad").with_suffix(suffix))
    weights = (tmp_path / "bad").with_suffix(".safetensors")
    data = bytearray(weights.read_bytes())
    data[-100] ^= 0xFF  # one weight changed: the card's sha256 no longer matches
    weights.write_bytes(bytes(data))
    command = ["rollout", "--model", str(tmp_path / "bad"), "--to", "b", "--no-canary"]
    assert main([*command, *_connection(name, where)]) == 1
    err = capsys.readouterr().err
    assert "b: error bad_model" in err and "sha256" in err and "0 of 1 instances updated" in err
    assert {s.planner.model_id for s in services} == {DEFAULT_ID}


def test_a_wildcard_push_reaches_no_instance(fleet, nudged_default):
    """One get on ``<ns>/<fleet>/*/model`` matches every instance's queryable: each refuses it."""
    name, where, services = fleet
    stem, _ = nudged_default
    writer = FrameWriter()
    card = json.loads(stem.with_suffix(".json").read_text())
    push = m.ModelPush(card=card, weights=writer.add_bytes(stem.with_suffix(".safetensors").read_bytes()))
    config = zenoh.Config()
    config.insert_json5("connect/endpoints", json.dumps([where]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(config) as session:
        time.sleep(0.3)
        replies = list(
            session.get(
                f"pickgraph/{name}/*/model",
                payload=writer.encode(push),
                encoding=zenoh.Encoding(FRAMES_ENCODING),
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=5.0,
            )
        )
    errors = [
        m.ErrorReply.model_validate_json(r.err.payload.to_bytes()) for r in replies if r.err is not None
    ]
    assert len(replies) == 2 and {(e.code, e.instance) for e in errors} == {
        ("wildcard_key", "a"),
        ("wildcard_key", "b"),
    }
    assert {s.planner.model_id for s in services} == {DEFAULT_ID}


def test_rollback_returns_to_the_previous_model(fleet, nudged_default, capsys):
    name, where, services = fleet
    stem, new_id = nudged_default
    with PickgraphClient(fleet=name, connect=[where]) as client, pytest.raises(PickgraphError) as nothing:
        client.rollback_model("a")
    assert nothing.value.code == "no_previous_model"
    assert main(["rollout", "--model", str(stem), "--no-canary", *_connection(name, where)]) == 0
    assert {s.planner.model_id for s in services} == {new_id}
    assert main(["rollout", "--rollback", *_connection(name, where)]) == 0
    out = capsys.readouterr().out
    assert f"a: {new_id} -> {DEFAULT_ID}" in out and "2 instances rolled back" in out, out
    assert {s.planner.model_id for s in services} == {DEFAULT_ID}


def test_pushing_the_model_already_served_keeps_the_rollback_target(fleet, nudged_default, capsys):
    name, where, services = fleet
    stem, new_id = nudged_default
    push = ["rollout", "--model", str(stem), "--to", "a", "--no-canary", *_connection(name, where)]
    assert main(push) == 0
    assert main(push) == 0  # again: a is on that model already
    assert main(["rollout", "--rollback", "--to", "a", *_connection(name, where)]) == 0
    out = capsys.readouterr().out
    assert f"a: {new_id} -> {new_id}" in out and f"a: {new_id} -> {DEFAULT_ID}" in out, out
    assert services[0].planner.model_id == DEFAULT_ID


def test_an_instance_takes_models_only_when_told_to(service_factory):
    plain = service_factory(instance="plain")
    client = PickgraphClient(fleet=plain.settings.fleet, connect=list(plain.settings.listen))
    with client, pytest.raises(PickgraphError) as refused:
        client.push_model(TYPES8, "plain")
    assert refused.value.code == "not_accepted" and "--accept-models" in refused.value.message
    assert plain.planner.model_id == DEFAULT_ID


def test_an_oversized_push_is_refused_before_it_is_sent(service_factory, tmp_path):
    accepting = service_factory(instance="big", accept_models=True)
    for suffix in (".safetensors", ".json"):
        shutil.copy(TYPES8.with_suffix(suffix), (tmp_path / "big").with_suffix(suffix))
    with (tmp_path / "big.safetensors").open("r+b") as weights:
        weights.truncate(m.MAX_MODEL_BYTES + 1)  # sparse: no 64 MiB written to disk
    client = PickgraphClient(fleet=accepting.settings.fleet, connect=list(accepting.settings.listen))
    with client, pytest.raises(PickgraphError) as refused:
        client.push_model(tmp_path / "big", "big")
    assert refused.value.code == "payload_too_large" and refused.value.field == "weights"


def test_a_restarted_instance_comes_back_with_its_last_model(serve_process, nudged_default, tmp_path):
    stem, new_id = nudged_default
    store, fleet, port = tmp_path / "store", unique_fleet(), free_port()
    args = ("--listen", endpoint(port), "--fleet", fleet, "--instance", "kept", "--accept-models")
    args += ("--model-store", str(store))
    first = serve_process(*args)
    first.wait_ready()
    connection = ["--fleet", fleet, "--connect", endpoint(port), "--no-canary"]
    assert main(["rollout", "--model", str(stem), *connection]) == 0
    assert main(["rollout", "--model", str(stem), *connection]) == 0  # a re-push keeps the one before
    assert first.stop() < 2.0
    for path in store.iterdir():  # readable like any other output, not 0600
        assert stat.S_IMODE(path.stat().st_mode) & 0o044 == 0o044, (path, oct(path.stat().st_mode))

    second = serve_process(*args)
    second.wait_ready()
    with PickgraphClient(fleet=fleet, connect=[endpoint(port)], wait=5.0) as client:
        assert client.info("kept").model_id == new_id
        assert client.rollback_model("kept").model_id == DEFAULT_ID  # the store kept the one before
