"""What an optimised XLA program does with its FFI calls' outputs (issue 45's all-zero states on a GPU).

warp-lang's FFI hands MuJoCo Warp the *input* buffer of every in-out argument (``_build_arg_list``) and relies on
XLA giving each aliased output that same buffer. An output XLA does not alias to its operand would never be
written. This reads an HLO text dump (``XLA_FLAGS=--xla_dump_to=DIR``, the ``*after_optimizations.txt`` files; or
``jax.jit(f).lower(...).compile().as_text()``) and prints, per custom call, how many of its outputs alias an
operand, and per dynamic-update-slice (a scan's stacked output) where its update comes from: through bitcasts,
copies and tuple elements back to a custom call's output index, a loop parameter or anything else.

    python scripts/evidence/hlo_aliasing.py FILE.txt [FILE.txt ...]
"""
from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path


@dataclass
class Instr:
    name: str
    shape: str
    opcode: str
    operands: list[str]
    args: str  # the text inside the parentheses (a parameter's number)
    attrs: str


def _closing(text: str, start: int) -> int:
    """Index just past the bracket that closes the one at ``start``."""
    depth = 0
    for i in range(start, len(text)):
        depth += text[i] in "({[" and 1 or (text[i] in ")}]" and -1 or 0)
        if depth == 0:
            return i + 1
    return len(text)


def parse(text: str) -> dict[str, dict[str, Instr]]:
    """Computations of an HLO module text: name -> {instruction name -> Instr}."""
    comps: dict[str, dict[str, Instr]] = {}
    current = None
    for line in text.splitlines():
        head = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{\s*$", line)
        if head and not line.startswith(" "):
            current = comps.setdefault(head.group(1), {})
            continue
        m = re.match(r"^\s*(?:ROOT )?%([\w.\-]+) = (.*)$", line)
        if not m or current is None:
            continue
        name, rest = m.groups()
        if rest.startswith("("):
            end = _closing(rest, 0)
            shape, rest = rest[:end], rest[end:].lstrip()
        else:
            shape, _, rest = rest.partition(" ")
        op = re.match(r"([\w\-]+)\(", rest)
        if not op:
            continue
        open_at = op.end() - 1
        close = _closing(rest, open_at)
        operands = re.findall(r"%([\w.\-]+)", rest[open_at:close])
        current[name] = Instr(name, shape, op.group(1), operands, rest[open_at + 1: close - 1], rest[close:])
    return comps


def n_outputs(shape: str) -> int:
    return len(re.findall(r"(?:pred|[fsu]\d+|bf16)\[", shape)) if shape.startswith("(") else 1


def aliased_outputs(ins: Instr) -> set[int]:
    m = re.search(r"output_to_operand_aliasing=\{(.*?)\}(?:, [a-z_]+=|$)", ins.attrs)
    return {int(k) for k in re.findall(r"\{(\d+)\}\s*:", m.group(1))} if m else set()


def origin(comp: dict[str, Instr], name: str, depth: int = 0) -> str:
    """Where a value comes from, through bitcasts, copies, reshapes and tuple elements."""
    ins = comp.get(name)
    if ins is None:
        return f"%{name} (outside this computation)"
    if depth > 20:
        return f"%{name} ..."
    if ins.opcode in ("bitcast", "copy", "reshape") and ins.operands:
        return f"{ins.opcode} <- " + origin(comp, ins.operands[0], depth + 1)
    if ins.opcode == "get-tuple-element":
        idx = re.search(r"index=(\d+)", ins.attrs)
        src = comp.get(ins.operands[0])
        if src is not None and src.opcode == "custom-call":
            out = int(idx.group(1)) if idx else -1
            alias = "aliased to an operand" if out in aliased_outputs(src) else "NOT aliased"
            return f"output {out} of custom-call %{src.name} ({alias})"
        if src is not None and src.opcode == "parameter":
            return f"element {idx.group(1) if idx else '?'} of the loop's parameter %{src.name}"
        return f"element {idx.group(1) if idx else '?'} of " + origin(comp, ins.operands[0], depth + 1)
    if ins.opcode == "parameter":
        return f"parameter %{name}"
    return f"{ins.opcode} %{name}"


def report(path: Path) -> list[str]:
    comps = parse(path.read_text())
    lines = [f"# {path.name}"]
    fused = {m for comp in comps.values() for i in comp.values() if i.opcode == "fusion"
             for m in re.findall(r"calls=%([\w.\-]+)", i.attrs)}
    for cname, comp in comps.items():
        if cname in fused:  # a fusion's body: read through its fusion instruction
            continue
        for ins in comp.values():
            if ins.opcode == "custom-call":
                n, al = n_outputs(ins.shape), aliased_outputs(ins)
                target = re.search(r'custom_call_target="([^"]+)"', ins.attrs)
                lines.append(f"{cname}: custom-call %{ins.name} ({target.group(1)[-40:] if target else '?'}): "
                             f"{len(al)} of {n} outputs aliased" + ("" if len(al) == n else
                             f"; not: {sorted(set(range(n)) - al)[:20]}"))
            if ins.opcode in ("fusion", "dynamic-update-slice"):
                called = re.search(r"calls=%([\w.\-]+)", ins.attrs) if ins.opcode == "fusion" else None
                body = comps.get(called.group(1), {}) if called else {}
                dus = [i for i in body.values() if i.opcode == "dynamic-update-slice"]
                for d in dus or ([ins] if ins.opcode == "dynamic-update-slice" else []):
                    upd = d.operands[1] if len(d.operands) > 1 else None
                    if upd is None:
                        continue
                    where = origin(comp, upd)
                    if body:  # inside a fusion the update is one of its parameters (the fusion's operand of that
                        # number) or computed in the fusion itself
                        pnum = param_number(body, origin_name(body, upd))
                        where = (origin(comp, ins.operands[pnum]) if pnum is not None and pnum < len(ins.operands)
                                 else "computed in the fusion: " + origin(body, upd))
                    lines.append(f"{cname}: dynamic-update-slice in %{ins.name} {ins.shape}: update <- {where}")
    return lines


def origin_name(comp: dict[str, Instr], name: str) -> str:
    """The first non-bitcast/copy/reshape producer's name (inside a fusion: usually a parameter)."""
    ins = comp.get(name)
    while ins is not None and ins.opcode in ("bitcast", "copy", "reshape") and ins.operands:
        name, ins = ins.operands[0], comp.get(ins.operands[0])
    return name


def param_number(comp: dict[str, Instr], name: str) -> int | None:
    ins = comp.get(name)
    return int(ins.args) if ins is not None and ins.opcode == "parameter" and ins.args.isdigit() else None


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__.split("\n\n")[-1].strip())
        return 2
    for f in argv:
        print("\n".join(report(Path(f))))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
