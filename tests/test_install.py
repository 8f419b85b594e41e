"""feswarm as a user installs it: the CLI's --version and plain --help, and a non-editable
install into a fresh venv that runs a shipped scenario from another directory.

The install is built from exactly the files deploy/Dockerfile copies into the image, so a
file the install needs but the image lacks fails here and not only in a container build.
The fresh venv borrows the dependencies (numpy, scipy, zenoh, ...) of the running one
through a .pth line instead of downloading them: only feswarm itself is installed, which
takes seconds. A plain path line in a .pth file adds that folder to sys.path after the
venv's own site-packages, and the .pth files in it (the editable install's finder) are not
run, so the feswarm that is imported is the installed one.
"""

from __future__ import annotations

import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

import pytest

import feswarm
from feswarm import cli
from feswarm.kernel.results import read_summary
from tests.conftest import ROOT

INSTALL_TIMEOUT_S = 240  # a pip build with isolation fetches setuptools
RUN_TIMEOUT_S = 180
#: RST and Sphinx markup that must not reach a terminal.
MARKUP = re.compile(r"``|:(math|func|class|mod|ref):`|\.\. \w+::")


def test_version_is_the_installed_distributions(capsys):
    assert feswarm.__version__ == importlib.metadata.version("feswarm")
    with pytest.raises(SystemExit) as exit_:
        cli.main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == f"feswarm {feswarm.__version__}"


@pytest.mark.multiprocess
@pytest.mark.parametrize("command", sorted(cli.EXIT_AT_ONCE))
def test_a_process_that_exits_at_once_keeps_its_exit_code_and_its_last_words(command):
    """A monitor, plant or agent ends with os._exit (cli.run: no interpreter teardown):
    its exit code and what it wrote last still come out, as without it."""
    proc = subprocess.run([sys.executable, "-m", "feswarm", command, "--scenario",
                           "no-such-scenario", "--id", "f1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == cli.ExitStatus.CONFIG, proc.stderr
    assert "no-such-scenario" in proc.stderr.splitlines()[-1], proc.stderr


@pytest.mark.parametrize("command", [None, *cli.COMMANDS])
def test_help_is_plain_text(command):
    parser = cli.build_parser() if command is None else cli.command_parser(command)
    text = parser.format_help()
    assert not MARKUP.search(text), text


def dockerfile_sources() -> list[tuple[str, str]]:
    """(source, destination) of every file or folder deploy/Dockerfile copies into the
    source tree it installs from (/opt/feswarm/src/); destinations relative to it."""
    copies = []
    for line in (ROOT / "deploy" / "Dockerfile").read_text().splitlines():
        if m := re.fullmatch(r"COPY\s+(\S+)\s+/opt/feswarm/src/(\S*)", line.strip()):
            src, dst = m.groups()
            copies.append((src, dst if dst and not dst.endswith("/")
                           else dst + Path(src).name))
    assert copies, "deploy/Dockerfile copies nothing into /opt/feswarm/src/"
    return copies


def source_files() -> set[str]:
    """The modules and scenarios of the source tree, as paths in site-packages: the
    package-dir mapping of pyproject.toml (agents/ installs as feswarm/agents/, ...)."""
    mapping = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {"feswarm": "feswarm", **{src: pkg.replace(".", "/")
                                        for pkg, src in mapping["package-dir"].items()}}
    return {f"{dest}/{p.relative_to(ROOT / src).as_posix()}"
            for src, dest in folders.items() for p in (ROOT / src).rglob("*")
            if p.suffix in (".py", ".toml") and "__pycache__" not in p.parts}


def fresh_venv(where: Path) -> Path:
    """A venv without pip (the running one's pip installs into it) that sees the running
    one's packages after its own; its python."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(where)], check=True)
    python = where / "bin" / "python"
    site = Path(subprocess.run([python, "-c", "import sysconfig; "
                                "print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True).stdout.strip())
    borrowed = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "borrowed-dependencies.pth").write_text("\n".join(sorted(borrowed)) + "\n")
    return python


@pytest.mark.multiprocess
def test_a_non_editable_install_runs_a_shipped_scenario_from_anywhere(tmp_path):
    src = tmp_path / "src"
    for source, dest in dockerfile_sources():
        target = src / dest
        target.parent.mkdir(parents=True, exist_ok=True)
        if (ROOT / source).is_dir():
            shutil.copytree(ROOT / source, target,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(ROOT / source, target)
    python = fresh_venv(tmp_path / "venv")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "FESWARM_SCENARIOS")}
    env["PATH"] = f"{python.parent}{os.pathsep}{env.get('PATH', '')}"
    pip = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                          "--quiet", "--no-deps", str(src)], capture_output=True, text=True,
                         env=env, timeout=INSTALL_TIMEOUT_S)
    assert pip.returncode == 0, pip.stdout + pip.stderr

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run(
        [python, "-c", "import feswarm, feswarm.scenarios, sysconfig; "
         "print(feswarm.__file__); print(sysconfig.get_paths()['purelib'])"],
        cwd=elsewhere, env=env, check=True, capture_output=True, text=True).stdout.split()
    site = Path(where[1])
    assert Path(where[0]).is_relative_to(site), f"feswarm imported from {where[0]}"
    assert not {"agents", "plant", "bridge", "deploy"} & {p.stem for p in site.iterdir()}
    # Every module and scenario of the source tree is installed: a package missing from
    # pyproject.toml's list still imports in an editable install, but not here.
    installed = {p.relative_to(site).as_posix() for p in (site / "feswarm").rglob("*")
                 if p.suffix in (".py", ".toml")}
    assert installed == source_files()

    feswarm_bin = str(python.parent / "feswarm")
    version = subprocess.run([feswarm_bin, "--version"], cwd=elsewhere, env=env, check=True,
                             capture_output=True, text=True).stdout.strip()
    assert version == f"feswarm {importlib.metadata.version('feswarm')}"

    run = subprocess.run([feswarm_bin, "run", "formation", "--duration", "2", "--no-progress"],
                         cwd=elsewhere, env=env, capture_output=True, text=True,
                         timeout=RUN_TIMEOUT_S, stdin=subprocess.DEVNULL)
    assert run.returncode == 0, (run.stdout + run.stderr)[-4000:]
    # The results go under the working directory, as the README's quick start says.
    summary = read_summary(elsewhere / "results" / "formation" / "latest")
    assert (summary.scenario, summary.duration_s, summary.interrupted) == ("formation", 2.0,
                                                                            False)
