"""Model roll-out over zenoh: ``pickgraph rollout`` and the ``model`` endpoint of each instance."""

from __future__ import annotations

import shutil
import threading
import time

import pytest

from pickgraph.cli import main
from pickgraph.clients.client import PickgraphClient, PickgraphError
from tests.conftest import REPO, endpoint, example_scene, free_port, unique_fleet

TYPES8 = REPO / "pickgraph" / "models" / "types8"
DEFAULT_ID = "pg-5a07a5349ad6"
TYPES8_ID = "pg-8a37bcb1b048"


@pytest.fixture
def fleet(service_factory):
    """Two instances of one fleet that take models; the second connects to the first."""
    name, first_port = unique_fleet(), free_port()
    a = service_factory(fleet=name, instance="a", listen=(endpoint(first_port),), accept_models=True)
    b = service_factory(
        fleet=name, instance="b", listen=(endpoint(free_port()),), connect=(endpoint(first_port),),
        accept_models=True,
    )  # fmt: skip
    return name, endpoint(first_port), (a, b)


def _connection(name: str, where: str) -> list[str]:
    return ["--fleet", name, "--connect", where]


def test_a_rolling_update_reaches_every_instance_while_the_fleet_keeps_answering(fleet, capsys):
    name, where, services = fleet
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

    with PickgraphClient(fleet=name, connect=[where]) as watcher:  # the fleet has formed
        give_up = time.monotonic() + 10
        while watcher.discover() != ["a", "b"] and time.monotonic() < give_up:
            time.sleep(0.05)
    worker = threading.Thread(target=keep_deciding)
    worker.start()
    try:
        assert deciding.wait(10)
        before = answered
        assert main(["rollout", "--model", str(TYPES8), *_connection(name, where)]) == 0
        time.sleep(0.2)  # and it goes on answering on the new model
    finally:
        stop.set()
        worker.join(10)
    out = capsys.readouterr().out
    assert f"a: {DEFAULT_ID} -> {TYPES8_ID}" in out and f"b: {DEFAULT_ID} -> {TYPES8_ID}" in out
    assert {s.planner.model_id for s in services} == {TYPES8_ID}
    assert answered > before and failures == []


def test_a_corrupted_model_is_refused_and_the_old_one_kept(fleet, tmp_path, capsys):
    name, where, services = fleet
    for suffix in (".safetensors", ".json"):
        shutil.copy(TYPES8.with_suffix(suffix), (tmp_path / "bad").with_suffix(suffix))
    weights = (tmp_path / "bad").with_suffix(".safetensors")
    data = bytearray(weights.read_bytes())
    data[-100] ^= 0xFF  # one weight changed: the card's sha256 no longer matches
    weights.write_bytes(bytes(data))
    assert main(["rollout", "--model", str(tmp_path / "bad"), "--to", "b", *_connection(name, where)]) == 1
    err = capsys.readouterr().err
    assert "b: error bad_model" in err and "sha256" in err and "0 of 1 instances updated" in err
    assert {s.planner.model_id for s in services} == {DEFAULT_ID}


def test_an_instance_takes_models_only_when_told_to(service_factory):
    plain = service_factory(instance="plain")
    client = PickgraphClient(fleet=plain.settings.fleet, connect=list(plain.settings.listen))
    with client, pytest.raises(PickgraphError) as refused:
        client.push_model(TYPES8, "plain")
    assert refused.value.code == "not_accepted" and "--accept-models" in refused.value.message
    assert plain.planner.model_id == DEFAULT_ID
