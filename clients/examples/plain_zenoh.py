"""Call the planner service with plain zenoh: no pickgraph import, a JSON text in, a JSON reply out.

    python clients/examples/plain_zenoh.py pickgraph/examples/stacks_18.json [tcp/127.0.0.1:7447]

This is all another language needs (see proto/PROTOCOL.md): open a zenoh session, send the JSON
request to ``pickgraph/<fleet>/decide`` with encoding application/json, read one reply; an error
reply carries ``{"code", "message", "field", "entity"}``. An ``ok`` reply's ``action`` is ``place``
(put ``object`` into ``goal``) or ``set_aside`` (put it on the table); either way ``target`` is the
pose to put it at, and ``outlook`` says how many set-asides the task still needs.
"""

from __future__ import annotations

import json
import sys
import time

import zenoh


def decide(scene_json: str, endpoint: str = "tcp/127.0.0.1:7447", fleet: str = "default") -> dict:
    """The service's reply to one decide request, as a dict; an error reply becomes {"error": {...}}."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    request = json.dumps({"protocol": "pickgraph/1", "scene": json.loads(scene_json)})
    with zenoh.open(config) as session:
        # A fresh session may not have heard of the service's queryable yet: retry an empty answer.
        for _ in range(100):
            replies = list(
                session.get(
                    f"pickgraph/{fleet}/decide",
                    payload=request,
                    encoding=zenoh.Encoding.APPLICATION_JSON,
                    timeout=2.0,
                )
            )
            if replies:
                reply = replies[0]
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_string())
                assert reply.err is not None  # a reply is either ok or err
                return {"error": json.loads(reply.err.payload.to_string())}
            time.sleep(0.02)
    return {"error": {"code": "unavailable", "message": "no planner instance answered"}}


if __name__ == "__main__":
    with open(sys.argv[1]) as scene_file:
        text = scene_file.read()
    answer = decide(text, *sys.argv[2:3])
    print(json.dumps(answer, indent=2))
    if answer.get("status") == "ok":
        where = answer["goal"]["id"] if answer["action"] == "place" else "the table"
        print(f"{answer['action']}: {answer['object']['id']} -> {where} at {answer['target']['position']}")
