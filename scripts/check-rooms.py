#!/usr/bin/env python3
"""The one-way doors between the rooms of adsim-io (issue 12), checked over the source.

adsim-io is split into top-level modules ("rooms"), each of which may use only some others:

    protocol -> (nothing of ours; adsim-core only)
    run      -> protocol
    engine   -> protocol, run, serial
    sim      -> protocol, run
    serial   -> (nothing of ours)

`testing` and `fuzzing` are harnesses: they may use any room, and no room may use them. The
crate root (`lib.rs`) only declares the rooms and the aliases of the old paths.

Every path that names a module of the crate is checked: `crate::room::…` (also inside
`use crate::{a::…, b::…}` groups and in expressions), and `super::…` chains that climb out of
the file's room. The old top-level aliases (`crate::hmr2300`, `crate::offline`, …) count as the
room they point into. Comments, strings and character literals are skipped.

Usage: scripts/check-rooms.py [SRC_DIR]   (default crates/adsim-io/src)
Prints each offending file:line and exits 1 if any door is crossed the wrong way.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOMS = {
    "protocol": set(),
    "run": {"protocol"},
    "engine": {"protocol", "run", "serial"},
    "sim": {"protocol", "run"},
    "serial": set(),
}
HARNESSES = {"testing", "fuzzing"}
# The old paths, kept as `pub use` aliases at the crate root: the room each points into.
ALIASES = {
    "decode": "protocol",
    "hmr2300": "protocol",
    "xbow": "protocol",
    "z12": "protocol",
    "align": "engine",
    "calfile": "engine",
    "pipeline": "engine",
    "offline": "engine",
    "runcal": "engine",
    "record": "run",
}

IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def blank_comments_and_literals(text: str) -> str:
    """The source with comments, strings and char literals replaced by spaces (newlines kept)."""
    out = []
    i, n = 0, len(text)

    def blank(s: str) -> str:
        return "".join(c if c == "\n" else " " for c in s)

    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(blank(text[i:j]))
            i = j
        elif text.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append(blank(text[i:j]))
            i = j
        elif (m := re.match(r'b?r(#*)"', text[i:])) and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            end = '"' + m.group(1)
            j = text.find(end, i + m.end())
            j = n if j < 0 else j + len(end)
            out.append(blank(text[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append(blank(text[i : j + 1]))
            i = j + 1
        elif c == "'":
            # A char literal ('x', '\n', '\u{1F600}') or a lifetime ('a): only the former is skipped.
            m = re.match(r"'(\\(u\{[0-9a-fA-F]+\}|x[0-9a-fA-F]{2}|.)|[^\\'])'", text[i:])
            if m:
                out.append(blank(m.group(0)))
                i += m.end()
            else:
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def module_path(src: Path, file: Path) -> list[str]:
    parts = list(file.relative_to(src).with_suffix("").parts)
    if parts[-1] in ("mod", "lib"):
        parts.pop()
    return parts


def group_heads(code: str, open_brace: int) -> list[tuple[str, int]]:
    """The first identifier of each top-level item of a `{a::x, b, c::{…}}` group, with offsets."""
    heads, depth, i, expect = [], 0, open_brace + 1, True
    while i < len(code):
        c = code[i]
        if c == "{":
            depth += 1
        elif c == "}":
            if depth == 0:
                break
            depth -= 1
        elif c == "," and depth == 0:
            expect = True
        elif expect and (m := IDENT.match(code, i)):
            heads.append((m.group(0), i))
            expect = False
            i = m.end()
            continue
        i += 1
    return heads


def inline_module_depth(code: str) -> list[int]:
    """For each offset, how many inline `mod name { … }` blocks enclose it."""
    depth_at = [0] * (len(code) + 1)
    stack: list[int] = []  # the brace depth at which each enclosing inline module opened
    brace, last = 0, 0
    for m in re.finditer(r"\bmod\s+[A-Za-z_][A-Za-z0-9_]*\s*\{|[{}]", code):
        depth_at[last : m.start()] = [len(stack)] * (m.start() - last)
        tok = m.group(0)
        if tok == "}":
            brace -= 1
            if stack and stack[-1] == brace:
                stack.pop()
        else:
            if tok != "{":
                stack.append(brace)
            brace += 1
        depth_at[m.start() : m.end()] = [len(stack)] * (m.end() - m.start())
        last = m.end()
    depth_at[last:] = [len(stack)] * (len(code) + 1 - last)
    return depth_at


def check_file(src: Path, file: Path) -> list[str]:
    rel = file.relative_to(src)
    path = module_path(src, file)
    if not path:
        return []  # lib.rs: declarations and aliases only
    room = path[0]
    if room in HARNESSES:
        allowed = None  # anything
    elif room in ROOMS:
        allowed = ROOMS[room] | {room}
    else:
        return [f"{rel}:1: module `{room}` is not a room of adsim-io (add it to scripts/check-rooms.py)"]

    text = file.read_text(encoding="utf-8")
    code = blank_comments_and_literals(text)
    inline = inline_module_depth(code)

    def line_of(offset: int) -> int:
        return code.count("\n", 0, offset) + 1

    problems = []

    def judge(target: str, offset: int, how: str) -> None:
        target_room = ALIASES.get(target, target)
        if target_room in HARNESSES and room not in HARNESSES:
            problems.append(f"{rel}:{line_of(offset)}: room `{room}` uses the harness `{target}` ({how})")
            return
        if target_room not in ROOMS and target_room not in HARNESSES:
            problems.append(f"{rel}:{line_of(offset)}: `{how}` names `{target}`, which is not a room of adsim-io")
            return
        if allowed is not None and target_room not in allowed:
            doors = ", ".join(sorted(ROOMS[room])) or "nothing of adsim-io"
            problems.append(
                f"{rel}:{line_of(offset)}: room `{room}` must not use `{target_room}` ({how}); "
                f"its doors: {doors}"
            )

    for m in re.finditer(r"(?<![A-Za-z0-9_$])crate\s*::\s*", code):
        after = m.end()
        if code.startswith("{", after):
            for head, off in group_heads(code, after):
                judge(head, off, f"crate::{{{head}::…}}")
        elif im := IDENT.match(code, after):
            judge(im.group(0), after, f"crate::{im.group(0)}")

    # `super::super::x` that climbs above the room: the first identifier after the crate root.
    for m in re.finditer(r"(?<![A-Za-z0-9_:])((?:super\s*::\s*)+)([A-Za-z_][A-Za-z0-9_]*)", code):
        ups = m.group(1).count("super")
        here = path + ["<inline>"] * inline[m.start()]
        # Where the chain lands: `here` minus `ups` segments; then the named item.
        landing = len(here) - ups
        if landing < 0:
            problems.append(f"{rel}:{line_of(m.start())}: `super::` climbs above the crate root")
        elif landing == 0:
            judge(m.group(2), m.start(), f"{'super::' * ups}{m.group(2)}")
    return problems


def main() -> int:
    src = Path(sys.argv[1] if len(sys.argv) > 1 else "crates/adsim-io/src")
    if not src.is_dir():
        print(f"check-rooms: {src}: not a directory", file=sys.stderr)
        return 2
    files = sorted(src.rglob("*.rs"))
    problems = [p for f in files for p in check_file(src, f)]
    for p in problems:
        print(p)
    if problems:
        print(f"check-rooms: {len(problems)} import(s) through a door that is not open (see the table in scripts/check-rooms.py)", file=sys.stderr)
        return 1
    print(f"check-rooms: {len(files)} files of {src}, every door one way")
    return 0


if __name__ == "__main__":
    sys.exit(main())
