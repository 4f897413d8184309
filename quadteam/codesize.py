"""The size of the code's units: ``python -m quadteam.codesize``.

Lists every class over :data:`CLASS_LIMIT` lines and every function over
:data:`FUNCTION_LIMIT` (nested functions count inside the one that holds
them) in ``quadteam/`` and ``train/``.  ``tests/test_layers.py`` holds the
list to :data:`KNOWN_LARGER`: a unit there may shrink, not grow, and no new
one may pass a limit.  The limits are the house's (its issue: no class over
~200 lines, no function over ~60); since 2026-12-18 every unit is within
them, so the list is empty and any unit that passes a limit fails the test.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

CLASS_LIMIT = 200
FUNCTION_LIMIT = 60
ROOTS = ("quadteam", "train")

# path:name -> lines when the ratchet was set; may only fall (empty: none left).
KNOWN_LARGER: dict[str, int] = {}


def units(root: Path) -> list[tuple[str, str, int]]:
    """``(path:name, 'class' or 'def', lines)`` of every class and function."""
    out = []
    for sub in ROOTS:
        for path in sorted((root / sub).rglob("*.py")):
            tree = ast.parse(path.read_text(), filename=str(path))
            rel = path.relative_to(root).as_posix()
            for node in ast.walk(tree):
                if isinstance(node, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
                    kind = "class" if isinstance(node, ast.ClassDef) else "def"
                    out.append((f"{rel}:{node.name}", kind, node.end_lineno - node.lineno + 1))
    return out


def over_limits(root: Path) -> dict[str, int]:
    """Every unit over its limit, by ``path:name`` (the largest of a repeated name)."""
    found: dict[str, int] = {}
    for name, kind, lines in units(root):
        limit = CLASS_LIMIT if kind == "class" else FUNCTION_LIMIT
        if lines > limit:
            found[name] = max(lines, found.get(name, 0))
    return found


def main() -> int:
    root = Path(__file__).resolve().parent.parent
    found = over_limits(root)
    print(f"over {CLASS_LIMIT} lines (class) or {FUNCTION_LIMIT} (function): {len(found)}")
    for name, lines in sorted(found.items(), key=lambda kv: -kv[1]):
        known = KNOWN_LARGER.get(name)
        note = "new" if known is None else ("grew" if lines > known else f"known ({known})")
        print(f"  {lines:4d}  {name}  [{note}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
