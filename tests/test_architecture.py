"""The package arrows of docs/architecture.md, checked on the import statements."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package → top-level modules it must not import (anywhere in its files, unless excepted)
FORBIDDEN = {
    "hman_driver": {"realtime", "estimation", "sim_backend", "recognition"},
    "estimation": {"can", "canopen", "realtime", "hman_driver", "sim_backend", "recognition"},
    "recognition": {"can", "canopen", "realtime", "sim_backend"},
    # the recording format, its writer process, reader and recover: the one part of recognition
    # the loop imports; it imports neither the loop nor the rest of recognition (hman_driver only
    # for type annotations of the hand-off)
    "recognition/recording": {"can", "canopen", "realtime", "sim_backend", "recognition.classify",
                              "recognition.features", "recognition.dataset", "recognition.report"},
    "realtime": {"sim_backend", "recognition"},
    "sim_backend": {"realtime", "estimation", "recognition"},
}
# The composition roots: the CLI and the benches start the built-in emulator (lazily); the CLI
# also runs recognition (`hman recognise`).
EXCEPT = {
    ("realtime", "sim_backend"): ("realtime/cli/", "realtime/bench/"),
    ("realtime", "recognition"): ("realtime/cli/",),
}
# package → modules of a forbidden package it may import all the same: the recording format, which
# both realtime and recognition need (its home is recognition.recording).
ALLOWED_MODULES: dict[tuple[str, str], set[str]] = {
    ("realtime", "recognition"): {"recognition.recording"},
}


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split(".")[0])
            found.add(node.module)
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_follow_the_arrows(package: str) -> None:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        found = imports(path)
        for mod in found & FORBIDDEN[package]:
            allowed = EXCEPT.get((package, mod), ())
            if allowed and rel.startswith(allowed):
                continue
            submodules = {m for m in found if m.startswith(mod + ".")}
            ok = ALLOWED_MODULES.get((package, mod), set())
            if submodules and all(any(m == a or m.startswith(a + ".") for a in ok) for m in submodules):
                continue
            bad.append(f"{rel} imports {mod}")
    assert not bad, "\n".join(bad)
