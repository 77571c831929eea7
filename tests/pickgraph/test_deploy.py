"""Deployment files, checked without docker or systemd: each names commands and flags that exist,
the image installs what the repository has, the wheel carries ``py.typed`` and the licence, files
are readable."""

from __future__ import annotations

import configparser
import re
import shlex
import shutil
import stat
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import yaml

from pickgraph.cli import COMMANDS, build_parser
from tests.helpers import REPO


def assert_pickgraph_command(argv: list[str]) -> None:
    """``argv`` (without the program) is a pickgraph subcommand whose flags the parser takes."""
    assert argv[0] in COMMANDS, argv
    try:
        build_parser().parse_args(argv)
    except SystemExit as exc:
        raise AssertionError(f"pickgraph does not take {argv}") from exc


def test_compose_file_runs_two_routers_and_two_instances_on_both():
    compose = yaml.safe_load((REPO / "compose.yaml").read_text())
    services = compose["services"]
    routers = {name for name, s in services.items() if s["command"][0] == "router"}
    instances = {name for name, s in services.items() if s["command"][0] == "serve"}
    assert len(routers) == 2 and len(instances) == 2
    for service in services.values():
        assert_pickgraph_command(service["command"])
        assert service["build"] == "." and service["image"] == "pickgraph"
    for name in routers:  # each router links to the other one
        other = (routers - {name}).pop()
        assert f"tcp/{other}:7447" in services[name]["command"]
    for name in instances:
        command = services[name]["command"]
        assert {f"--connect=tcp/{r}:7447" for r in routers} <= set(command)
        assert f"--instance={name}" in command
        assert_pickgraph_command(services[name]["healthcheck"]["test"][2:])
        assert set(services[name]["depends_on"]) == routers
        # The model store is the volume, and the image makes it the unprivileged user's.
        (store,) = [arg.split("=", 1)[1] for arg in command if arg.startswith("--model-store=")]
        assert [volume.split(":")[1] for volume in services[name]["volumes"]] == [store]
        assert f"install -d -o pickgraph -g pickgraph {store}" in (REPO / "Dockerfile").read_text()


def test_dockerfile_copies_what_exists_and_pins_torch_as_dev_does():
    dockerfile = (REPO / "Dockerfile").read_text()
    copied = [
        word for line in dockerfile.splitlines() if line.startswith("COPY ") for word in line.split()[1:-1]
    ]
    assert copied and all((REPO / path).exists() for path in copied), copied
    packages = {
        d.split("/")[0]
        for d in re.findall(r'"pickgraph\.\w+" = "(\w+)"', (REPO / "pyproject.toml").read_text())
    }
    assert packages <= set(copied), packages - set(copied)
    dev_pin = re.search(r'TORCH_PIN="([^"]+)"', (REPO / "dev").read_text())
    assert dev_pin is not None and f'TORCH_SPEC="{dev_pin.group(1)}"' in dockerfile
    assert 'ENTRYPOINT ["pickgraph"]' in dockerfile and "\nUSER pickgraph\n" in dockerfile


@pytest.mark.parametrize("unit", ["pickgraph-router.service", "pickgraph@.service"])
def test_systemd_units_name_existing_commands(unit):
    parser = configparser.ConfigParser(strict=True, interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]  # systemd keys are case-sensitive
    parser.read(REPO / "deploy" / unit)
    service = parser["Service"]
    argv = shlex.split(service["ExecStart"].replace("%i", "arm1").replace("%H", "host"))
    assert Path(argv[0]).name == "pickgraph"  # the console script of pyproject.toml
    assert_pickgraph_command(argv[1:])
    assert service["KillSignal"] == "SIGTERM" and float(service["TimeoutStopSec"]) > 2.0
    assert service["User"] == "pickgraph" and parser["Install"]["WantedBy"] == "multi-user.target"


def test_changelog_has_this_version():
    from pickgraph import __version__

    changelog = (REPO / "CHANGELOG.md").read_text()
    assert "## [Unreleased]" in changelog and f"## [{__version__}]" in changelog


@pytest.mark.subprocess
def test_the_wheel_carries_py_typed_and_its_licence(tmp_path):
    """Built from a copy of the sources (a build in the work tree would leave build/ behind)."""
    source = tmp_path / "src"
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, source / name)
    for folder in ("pickgraph", "cmdline", "policy", "proto", "service", "clients", "plugins", "ros2"):
        shutil.copytree(REPO / folder, source / folder, ignore=shutil.ignore_patterns("__pycache__"))
    build = [
        sys.executable,
        "-m",
        "pip",
        "wheel",
        "--no-deps",
        "--no-build-isolation",
        "-q",
        "-w",
        str(tmp_path),
    ]
    subprocess.run([*build, "."], cwd=source, check=True, capture_output=True, timeout=300)
    (wheel,) = tmp_path.glob("pickgraph-*.whl")
    files = zipfile.ZipFile(wheel)
    assert "pickgraph/py.typed" in files.namelist()
    (metadata,) = [name for name in files.namelist() if name.endswith(".dist-info/METADATA")]
    assert "\nLicense: Apache-2.0\n" in files.read(metadata).decode()
    (licence,) = [name for name in files.namelist() if name.endswith("LICENSE")]
    assert files.read(licence) == (REPO / "LICENSE").read_bytes()


def test_model_files_are_as_readable_as_any_other_output(tmp_path):
    from pickgraph.policy import checkpoint
    from pickgraph.policy.network import PolicyConfig, TwoGNNPolicy

    weights = checkpoint.save(tmp_path / "model", TwoGNNPolicy(PolicyConfig(n_types=2)), {})
    other = tmp_path / "other.txt"
    other.write_bytes(b"any output")
    mode = stat.S_IMODE(other.stat().st_mode)
    assert stat.S_IMODE(weights.stat().st_mode) == mode
    assert stat.S_IMODE(weights.with_suffix(".json").stat().st_mode) == mode
