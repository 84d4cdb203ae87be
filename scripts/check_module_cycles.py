#!/usr/bin/env python3
"""Fails when the modules of a crate import each other in a cycle.

    python3 scripts/check_module_cycles.py [CRATE_DIR ...]     (default: every workspace member)

A module is a source file (`src/a/b.rs` or `src/a/b/mod.rs` is `a::b`). Module A depends on module
B when A names a path into B (`use crate::b::...`, `use super::b`, `crate::b::f()` in code, `self::`
for children), B being neither A itself nor one of A's ancestors (a child naming its parent's items
is how Rust modules are built) nor a descendant of A. Unit tests (`#[cfg(test)] mod tests`, to the end
of their file) are left out. A cycle among the rest (found with Tarjan's strongly connected
components) is printed with one path of each edge, and the exit code is 1. Standard library only.
"""
import os
import re
import sys

IDENT = r"[A-Za-z_][A-Za-z0-9_]*"


def modules(src):
    """{module path tuple: file} for every .rs file under src (lib.rs/main.rs are the root)."""
    out = {}
    for root, _dirs, files in os.walk(src):
        for f in files:
            if not f.endswith(".rs"):
                continue
            rel = os.path.relpath(os.path.join(root, f), src)
            parts = rel[:-3].split(os.sep)
            if parts[0] == "bin":
                continue  # binaries are crates of their own
            if parts[-1] == "mod":
                parts = parts[:-1]
            if parts in (["lib"], ["main"]):
                parts = []
            out.setdefault(tuple(parts), os.path.join(root, f))
    return out


def strip(text):
    """The text without comments, string literals and the trailing unit-test module."""
    text = re.sub(r"//[^\n]*", "", text)
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    text = re.sub(r'"(?:\\.|[^"\\])*"', '""', text)
    m = re.search(r"#\[cfg\(test\)\]\s*(?:#\[[^\]]*\]\s*)*mod\s+" + IDENT + r"\s*\{", text)
    return text[: m.start()] if m else text


def expand(tree):
    """The paths of a use tree such as `a::{b, c::{d, e}}` (spaces removed)."""
    depth, start = 0, None
    for i, ch in enumerate(tree):
        if ch == "{":
            if depth == 0:
                start = i
            depth += 1
        elif ch == "}":
            depth -= 1
            if depth == 0:
                prefix, inner = tree[:start], tree[start + 1 : i]
                parts, d, last = [], 0, 0
                for j, c in enumerate(inner):
                    if c == "{":
                        d += 1
                    elif c == "}":
                        d -= 1
                    elif c == "," and d == 0:
                        parts.append(inner[last:j])
                        last = j + 1
                parts.append(inner[last:])
                return [p for part in parts if part for p in expand(prefix + part)]
    return [tree]


def named_paths(text, here):
    """Absolute module paths (tuples of identifiers) the text names, seen from module `here`."""
    paths = []
    for m in re.finditer(r"\buse\s+([^;]+);", text):
        paths += expand(re.sub(r"\s+", "", m.group(1)))
    paths += re.findall(r"\b(?:crate|super|self)(?:::" + IDENT + r")+", text)
    out = []
    for p in paths:
        p = re.sub(r"\bas" + IDENT + "$", "", p)  # `x as y` with spaces removed
        segs = [s for s in p.split("::") if s and s != "*"]
        if not segs:
            continue
        if segs[0] == "crate":
            base, rest = [], segs[1:]
        elif segs[0] in ("super", "self"):
            base = list(here)
            rest = segs
            while rest and rest[0] in ("super", "self"):
                if rest[0] == "super" and base:
                    base.pop()
                rest = rest[1:]
        else:
            continue  # an external crate, or a name in scope
        out.append(tuple(base + rest))
    return out


def graph(mods):
    edges = {}
    for here, path in mods.items():
        text = strip(open(path, encoding="utf-8").read())
        for named in named_paths(text, here):
            # The longest module that is a prefix of the named path.
            target = max((m for m in mods if named[: len(m)] == m), key=len, default=())
            if target == here or here[: len(target)] == target or target[: len(here)] == here:
                continue  # itself, an ancestor, or a descendant
            edges.setdefault(here, {}).setdefault(target, "::".join(("crate",) + named))
    return edges


def cycles(nodes, edges):
    index, low, stack, on, out, n = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10000)
    for v in nodes:
        if v not in index:
            visit(v)
    return out


def members(top):
    text = open(os.path.join(top, "Cargo.toml"), encoding="utf-8").read()
    m = re.search(r"members\s*=\s*\[([^\]]*)\]", text)
    return [os.path.join(top, s) for s in re.findall(r'"([^"]+)"', m.group(1))] if m else []


def main():
    top = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    crates = sys.argv[1:] or members(top)
    bad = 0
    for crate in crates:
        src = os.path.join(crate, "src")
        if not os.path.isdir(src):
            continue
        mods = modules(src)
        edges = graph(mods)
        for comp in cycles(list(mods), edges):
            bad += 1
            name = lambda m: "::".join(m) or "(crate root)"
            print(f"{os.path.relpath(crate, top)}: import cycle among " + ", ".join(name(m) for m in comp))
            for a in comp:
                for b, via in sorted(edges.get(a, {}).items()):
                    if b in comp:
                        print(f"    {name(a)} -> {name(b)}  (names {via})")
    if bad:
        sys.exit(1)
    print(f"no import cycles in {len(crates)} crates")


if __name__ == "__main__":
    main()
