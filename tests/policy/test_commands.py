"""The policy's subcommands, run as a user would."""

import json
import subprocess
import sys

from pickgraph.cli import build_parser, main


def test_every_subcommand_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, sub_parser in sub.choices.items():
        text = sub_parser.format_help()
        assert name in text and len(text) > 200, name


def test_every_command_help_is_written_for_its_user():
    """Each command's --help is its own text (what it does, an example), not its module's notes."""
    import importlib

    from pickgraph.cli import COMMANDS

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, sub_parser in sub.choices.items():
        text = sub_parser.format_help()
        assert f"pickgraph {name} " in text.split("example", 1)[-1], name
        assert "issue" not in text, name
        doc = (importlib.import_module(COMMANDS[name]).__doc__ or "").strip()
        assert doc not in text, name


def test_eval_reports_both_metrics_and_skips_what_the_model_cannot_do(tmp_path, capsys):
    out = tmp_path / "table2.json"
    assert main(["eval", "--scenario", "table2", "--runs", "3", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "acc. replay" in printed and "acc. end-of-ep." in printed
    points = json.loads(out.read_text())["table2"]["points"]
    assert [p["label"] for p in points] == [f"{n} types" for n in range(3, 9)]
    assert all(p["skipped"] is None and p["runs"] == 3 for p in points[:3])
    assert all("needs" in p["skipped"] for p in points[3:])  # the default model knows 5 types
    assert 0.0 <= points[0]["accuracy_replay"]["mean"] <= 1.0


def test_eval_refuses_a_broken_model_file_with_a_message(tmp_path):
    (tmp_path / "m.safetensors").write_bytes(b"junk")
    (tmp_path / "m.json").write_text("{}")
    done = subprocess.run(
        [sys.executable, "-m", "pickgraph", "eval", "--model", str(tmp_path / "m"), "--scenario", "table1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "error:" in done.stderr and "Traceback" not in done.stderr


def test_eval_plots_the_fig4_sweep(tmp_path):
    png = tmp_path / "fig4.png"
    assert main(["eval", "--scenario", "fig4", "--runs", "2", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_train_records_the_past_the_paper_options_in_the_model_card(tmp_path):
    out = tmp_path / "m"
    flags = ["--demos", "6", "--max-objects", "5", "--types", "2", "--layers", "1", "--hidden", "8"]
    flags += ["--epochs", "1", "--min-epochs", "0", "--quiet"]
    assert (
        main(["train", "--out", str(out), *flags, "--expert", "mobility", "--tasks", "both", "--later-ties"])
        == 0
    )
    card = json.loads(out.with_suffix(".json").read_text())
    stage = card["train"][0]
    assert card["training"]["start_validation_accuracy"] is None  # from scratch: no start to score
    assert stage["data"]["expert"] == "mobility" and stage["data"]["tasks"] == "both"
    assert stage["later_ties"] is True and stage["networks"] == "both"
    tuned = tmp_path / "goal"
    goal_only = ["--init", str(out), "--networks", "goal", "--goal-choices", "every", "--loss", "bce+list"]
    assert main(["train", "--out", str(tuned), *flags, *goal_only]) == 0
    card = json.loads(tuned.with_suffix(".json").read_text())
    stage = card["train"][0]
    # the start is scored, and fine-tuning keeps it unless an epoch beats it
    assert card["training"]["validation_accuracy"] >= card["training"]["start_validation_accuracy"] >= 0.0
    assert (stage["networks"], stage["goal_choices"], stage["init"]) == ("goal", "every", str(out))
    assert stage["loss"] == "bce+list"
