"""The numba kernels a service can call, found from the sources (not listed by hand),
and the ones a numba cache folder holds."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

from ..conftest import REPO_ROOT

#: Imports every service kind's node, then prints the project's modules it loaded.
_LOADED = """
import json, sys
from services.registry import KINDS, node_class_for
for kind in KINDS:
    node_class_for(kind)
root = sys.argv[1]
print(json.dumps(sorted(
    m.__file__ for m in list(sys.modules.values())
    if getattr(m, "__file__", None) and m.__file__.startswith(root)
    and "/.venv/" not in m.__file__
)))
"""


def _jit_call(node: ast.expr) -> ast.Call | None:
    """``node`` if it is ``njit(...)``/``jit(...)`` (or ``numba.njit(...)``)."""
    if not isinstance(node, ast.Call):
        return None
    f = node.func
    name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
    return node if name in ("njit", "jit") else None


def _true(call: ast.Call, keyword: str) -> bool:
    return any(
        k.arg == keyword
        and isinstance(k.value, ast.Constant)
        and k.value.value not in (False, None)
        for k in call.keywords
    )


def cached_kernels(path: Path) -> set[str]:
    """The cached, not-inlined kernels defined in the module at ``path``, named as numba
    names their cache index (``<module>.<qualname>-<first line>``; a function defined
    inside another is ``outer.locals.inner``)."""
    stem = path.stem
    found: set[str] = set()

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef):
                for deco in child.decorator_list:
                    call = _jit_call(deco)
                    if call is not None and _true(call, "cache") and not _true(call, "inline"):
                        first = child.decorator_list[0].lineno  # co_firstlineno
                        found.add(f"{stem}.{prefix}{child.name}-{first}")
                walk(child, f"{prefix}{child.name}.locals.")
            elif isinstance(child, ast.ClassDef):
                walk(child, f"{prefix}{child.name}.")

    walk(ast.parse(path.read_text()), "")
    return found


def service_kernels() -> dict[str, str]:
    """Every cached kernel of a module some service node imports: name -> its file."""
    loaded = subprocess.run(
        [sys.executable, "-c", _LOADED, str(REPO_ROOT)],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120, check=True,
    ).stdout  # fmt: skip
    kernels: dict[str, str] = {}
    for file in json.loads(loaded):
        for name in cached_kernels(Path(file)):
            kernels[name] = str(Path(file).relative_to(REPO_ROOT))
    return kernels


def cache_index(folder: Path) -> set[str]:
    """The kernels a numba cache folder (``NUMBA_CACHE_DIR``) holds compiled code of."""
    return {p.name.split(".py3")[0] for p in folder.rglob("*.nbi")}
