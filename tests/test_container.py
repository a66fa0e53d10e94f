"""The container files (no Docker engine runs here): what the Dockerfile promises, checked as text,
and that the commands it runs exist in the package."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from sepengine.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


def _instructions() -> list[tuple[str, str]]:
    text = (ROOT / "Dockerfile").read_text().replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def test_multi_stage_slim_non_root_with_healthcheck_and_volume() -> None:
    ins = _instructions()
    froms = [rest for word, rest in ins if word == "FROM"]
    assert len(froms) >= 2 and all("slim" in f for f in froms)
    users = [rest for word, rest in ins if word == "USER"]
    assert users and users[-1] not in ("root", "0")
    health = [rest for word, rest in ins if word == "HEALTHCHECK"]
    assert health and "/healthz" in health[0]
    volumes = [rest for word, rest in ins if word == "VOLUME"]
    assert volumes and "/data" in volumes[0]
    env = " ".join(rest for word, rest in ins if word == "ENV")
    assert "SEP_DATABASE_URL=sqlite:////data/" in env
    # the installed package has no repository around it: the image names its migrations folder
    migrations = re.search(r"SEP_MIGRATIONS_DIR=(\S+)", env)
    assert migrations and any(word == "COPY" and rest.split()[-1] == migrations.group(1) for word, rest in ins)
    assert ("ENTRYPOINT", '["sepengine"]') in ins and ("CMD", '["serve"]') in ins


def test_the_image_copies_what_exists() -> None:
    for word, rest in _instructions():
        if word == "COPY" and "--from" not in rest:
            for src in rest.split()[:-1]:
                assert (ROOT / src).exists(), f"COPY {src}: no such file in the repository"


def test_entrypoint_and_compose_commands_are_real_subcommands() -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    commands = set(sub.choices)
    assert {"serve", "worker"} <= commands
    compose = yaml.safe_load((ROOT / "compose.yaml").read_text())
    for name, svc in compose["services"].items():
        if "build" in svc:
            assert svc["command"][0] in commands, name
            assert re.match(r"postgresql\+psycopg://", svc["environment"]["SEP_DATABASE_URL"])


def test_the_image_compiles_the_kernels_at_build_time_for_its_user() -> None:
    ins = _instructions()
    runs = [rest for word, rest in ins if word == "RUN"]
    warm = [r for r in runs if "sepengine warm-up" in r]
    assert warm and "chown -R sep" in warm[0]
    # after the wheel is installed, before the image switches to its user
    order = [rest for _, rest in ins]
    assert order.index(warm[0]) > next(i for i, r in enumerate(order) if ".whl" in r and "pip install" in r)
    assert order.index(warm[0]) < next(i for i, (w, _) in enumerate(ins) if w == "USER")
    args = build_parser().parse_args(["warm-up", "--jobs", "1"])
    assert args.jobs == 1

