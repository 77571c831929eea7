"""The template distribution (examples/plugins) installed as a plugin author installs it.

A fresh virtual environment that sees .venv's packages (pickgraph among them) gets the template
and a distribution of broken plugins pip-installed into it, without network; then
``pickgraph plugin check`` and ``pickgraph demo`` run there as commands, as an author runs them.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

TEMPLATE = Path(__file__).resolve().parents[2] / "examples" / "plugins"

BAD_PYPROJECT = """\
[build-system]
requires = ["setuptools>=77"]
build-backend = "setuptools.build_meta"

[project]
name = "pickgraph-bad-plugins"
version = "0.0.1"

[project.entry-points."pickgraph.perception"]
wrong_type = "bad_plugins:WrongType"

[project.entry-points."pickgraph.motion"]
divide = "bad_plugins:Divide"

[tool.setuptools]
py-modules = ["bad_plugins"]
"""

BAD_PLUGINS = '''\
"""Plugins that break the contract."""


class WrongType:
    def perceive(self, frame):
        return {"entities": []}  # not a SceneGraph


class Divide:
    def plan(self, request):
        samples = 0
        return 1 / samples  # a bug, not a refusal
'''


@pytest.fixture(scope="module")
def author_env(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The python of a new environment over .venv with the template and the bad plugins installed."""
    root = tmp_path_factory.mktemp("author")
    env = root / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True)
    python = env / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    # addsitedir, not a bare path: .venv's own .pth files (pickgraph's editable finder) must run.
    ours = sysconfig.get_paths()["purelib"]
    (Path(site) / "overlay_dot_venv.pth").write_text(f"import site; site.addsitedir({ours!r})\n")
    template = shutil.copytree(
        TEMPLATE, root / "template", ignore=shutil.ignore_patterns("build", "*.egg-info")
    )
    bad = root / "bad"
    bad.mkdir()
    (bad / "pyproject.toml").write_text(BAD_PYPROJECT)
    (bad / "bad_plugins.py").write_text(BAD_PLUGINS)
    install = [
        sys.executable,
        "-m",
        "pip",
        "--python",
        str(python),
        "install",
        "--no-deps",
        "--no-build-isolation",
    ]
    subprocess.run([*install, "--no-index", "-q", str(template), str(bad)], check=True, cwd=root)
    return python


def pickgraph(python: Path, *args: str, timeout: float = 240.0) -> subprocess.CompletedProcess[str]:
    """``pickgraph ARGS`` in that environment, from a folder outside the repository."""
    return subprocess.run(
        [str(python), "-m", "pickgraph", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=python.parents[2],
    )


@pytest.mark.parametrize(("kind", "name"), [("perception", "blobs"), ("motion", "gantry"), ("sim", "gantry")])
def test_the_template_plugins_pass_the_check(author_env: Path, kind: str, name: str) -> None:
    done = pickgraph(author_env, "plugin", "check", kind, name)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "pickgraph-example-plugins 0.1.0" in done.stdout and " 0 failed" in done.stdout


def test_the_template_checks_itself_from_pytest(author_env: Path) -> None:
    """Its own tests (examples/plugins/tests) call check_plugin: the API an external package uses."""
    template = author_env.parents[2] / "template"
    done = subprocess.run(
        [str(author_env), "-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=template,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "4 passed" in done.stdout


@pytest.mark.parametrize(
    ("kind", "name", "says"),
    [
        ("perception", "wrong_type", "perceive() returned dict, not SceneGraph"),
        ("motion", "divide", "raised ZeroDivisionError: division by zero (at bad_plugins.py:"),
    ],
)
def test_a_broken_plugin_fails_the_check_without_a_traceback(
    author_env: Path, kind: str, name: str, says: str
) -> None:
    done = pickgraph(author_env, "plugin", "check", kind, name)
    assert done.returncode == 1, done.stdout + done.stderr
    assert says in done.stdout
    assert "Traceback" not in done.stdout + done.stderr


def test_the_demo_runs_the_gantry(author_env: Path) -> None:
    done = pickgraph(
        author_env,
        "demo",
        "--cell",
        "gantry",
        "--motion",
        "gantry",
        "--objects",
        "6",
        "--types",
        "2",
        "--seed",
        "0",
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "6/6 goals filled" in done.stdout


def test_a_motion_plugin_bug_ends_the_demo_without_a_traceback(author_env: Path) -> None:
    done = pickgraph(
        author_env, "demo", "--cell", "kinematic", "--motion", "divide", "--objects", "4", "--types", "2"
    )
    assert done.returncode not in (0, 3)
    assert "Traceback" not in done.stdout + done.stderr
    assert "ZeroDivisionError" in done.stdout + done.stderr
    assert "refused" not in done.stdout  # a bug is a plugin failure, not a refusal to ask around
    assert done.returncode == 4 and done.stderr.count("\n") == 1, done.stderr
    failure = "plugin_failed: motion 'divide': plan() raised ZeroDivisionError"
    assert done.stderr.startswith(failure), done.stderr


def test_the_demo_sees_through_the_template_perception(author_env: Path) -> None:
    done = pickgraph(
        author_env,
        "demo",
        "--cell",
        "kinematic",
        "--rgbd",
        "--perception",
        "blobs",
        "--objects",
        "4",
        "--types",
        "2",
    )
    assert done.returncode == 0, done.stdout + done.stderr
