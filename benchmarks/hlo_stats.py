"""Static numbers of a compiled XLA program, read off its optimized HLO text: op counts, while
loops and their trip counts, and a trip-count-weighted estimate of FLOPs and kernel-boundary bytes.

XLA's own ``compiled.cost_analysis()`` counts the body of every while loop once (checked on jax
0.10.2: a 100-trip fori_loop of a 64 x 64 matmul reports one matmul's 524,288 FLOPs), so for
programs with loops (the MPC's scans and while_loops) its totals are per trip, not per call.
``hlo_stats`` walks the computations from the entry with multiplicities: a while body counts
``known_trip_count`` times (XLA annotates it where the count is static; data-dependent loops
count once and are listed as unknown), both branches of a conditional count (an upper bound),
fusion bodies are costed but are not kernels.

Model (an estimate, documented so that its numbers can be checked):
- kernels: instructions of non-fusion computations other than parameter, constant, tuple,
  get-tuple-element, bitcast and the control ops (while, conditional, call): each is one kernel
  launch (or one library call) on a GPU; ``kernels_dynamic`` weights them by trip counts.
- flops: one per output element of each arithmetic elementwise op (add, multiply, compare,
  select, ...), one per input element of reduce / reduce-window, 2 x output x contracted size of
  dot, n log2 n compares per sorted row; inside fusions too.
- bytes: per kernel, the bytes of its operands plus its output (each kernel reads its inputs and
  writes its output once), weighted by trip counts: the traffic of this fusion structure if
  nothing stays in cache.
"""

from __future__ import annotations

import math
import re
from collections import Counter

_DTYPE_BYTES = {"pred": 1, "s8": 1, "u8": 1, "s16": 2, "u16": 2, "f16": 2, "bf16": 2,
                "s32": 4, "u32": 4, "f32": 4, "s64": 8, "u64": 8, "f64": 8, "c64": 8,
                "c128": 16, "token": 0}
_NOT_KERNELS = {"parameter", "constant", "tuple", "get-tuple-element", "bitcast", "while",
                "conditional", "call", "after-all", "partition-id", "replica-id",
                "opt-barrier"}
_ELEMENTWISE = {"add", "subtract", "multiply", "divide", "maximum", "minimum", "compare",
                "select", "and", "or", "xor", "not", "negate", "abs", "exponential", "log",
                "tanh", "sqrt", "rsqrt", "power", "remainder", "floor", "ceil", "sign",
                "cosine", "sine", "atan2", "clamp", "round-nearest-afz", "round-nearest-even",
                "logistic", "exponential-minus-one", "log-plus-one", "shift-left",
                "shift-right-logical", "shift-right-arithmetic", "is-finite", "cbrt", "tan",
                "erf", "convert"}
_TRANSCENDENTAL = {"exponential", "log", "tanh", "sqrt", "rsqrt", "power", "cosine", "sine",
                   "atan2", "logistic", "exponential-minus-one", "log-plus-one", "cbrt", "tan",
                   "erf"}
_ARRAY = re.compile(r"(pred|[sufc]\d+|bf16|token)\[([\d,]*)\]")
_HEADER = re.compile(r"^(ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")


def _split_shape(rest: str) -> tuple[str, str]:
    """'f32[2]{0} add(...)' or '(s32[], f32[2]) tuple(...)' -> (shape text, the remainder)."""
    if rest.startswith("("):
        depth = 0
        for i, ch in enumerate(rest):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0:
                return rest[:i + 1], rest[i + 1:].lstrip()
    head, _, tail = rest.partition(" ")
    return head, tail


def _arrays(shape: str) -> list[tuple[str, tuple[int, ...]]]:
    return [(t, tuple(int(d) for d in dims.split(",") if d)) for t, dims in _ARRAY.findall(shape)]


def _bytes(shape: str) -> int:
    return sum(_DTYPE_BYTES.get(t, 4) * math.prod(dims) for t, dims in _arrays(shape))


def _elements(shape: str) -> int:
    return sum(math.prod(dims) for _, dims in _arrays(shape))


def parse(text: str) -> tuple[dict, str | None]:
    """{computation: [instruction dict]}, entry name. An instruction: name, shape, opcode,
    operands (names), calls (computations it calls, with their role), trip (known trip count)."""
    comps, entry, cur = {}, None, None
    for line in text.splitlines():
        if cur is None:
            m = _HEADER.match(line)
            if m and "=" not in line.split("(")[0]:
                cur = m.group(2)
                comps[cur] = []
                if m.group(1):
                    entry = cur
            continue
        if line.strip() == "}":
            cur = None
            continue
        m = _INSTR.match(line)
        if not m:
            continue
        name, rest = m.group(1), m.group(2)
        shape, rest = _split_shape(rest)
        opcode = rest.split("(", 1)[0].strip()
        args = rest[len(opcode):]
        depth, end = 0, len(args)
        for i, ch in enumerate(args):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0 and i > 0:
                end = i
                break
        operands = re.findall(r"%([\w.\-]+)", args[:end + 1])
        attrs = args[end + 1:]
        calls = []
        for role in ("calls", "body", "condition", "to_apply"):
            for target in re.findall(role + r"=%([\w.\-]+)", attrs):
                calls.append((role, target))
        branches = re.search(r"branch_computations=\{([^}]*)\}", attrs)
        if branches:
            calls += [("branch", b) for b in re.findall(r"%([\w.\-]+)", branches.group(1))]
        for role in ("true_computation", "false_computation"):
            for target in re.findall(role + r"=%([\w.\-]+)", attrs):
                calls.append(("branch", target))
        trip = re.search(r'"known_trip_count":\{"n":"(\d+)"\}', attrs)
        comps[cur].append({"name": name, "shape": shape, "opcode": opcode,
                           "operands": operands, "calls": calls,
                           "trip": int(trip.group(1)) if trip else None, "attrs": attrs})
    return comps, entry


def _flops(ins: dict, shapes: dict) -> tuple[float, float]:
    op = ins["opcode"]
    if op in _ELEMENTWISE:
        n = _elements(ins["shape"])
        return float(n), float(n if op in _TRANSCENDENTAL else 0)
    if op in ("reduce", "reduce-window"):
        half = max(len(ins["operands"]) // 2, 1)
        return float(sum(_elements(shapes.get(o, "")) for o in ins["operands"][:half])), 0.0
    if op == "dot":
        lhs = _arrays(shapes.get(ins["operands"][0], ""))
        dims = re.search(r"lhs_contracting_dims=\{([\d,]*)\}", ins["attrs"])
        k = 1
        if lhs and dims:
            k = math.prod(lhs[0][1][int(d)] for d in dims.group(1).split(",") if d)
        return 2.0 * _elements(ins["shape"]) * k, 0.0
    if op == "sort":
        arr = _arrays(shapes.get(ins["operands"][0], "")) if ins["operands"] else []
        if arr and arr[0][1]:
            n = math.prod(arr[0][1])
            row = arr[0][1][-1]
            return float(n * max(math.log2(max(row, 2)), 1.0)), 0.0
    return 0.0, 0.0


def hlo_stats(text: str, top: int = 8) -> dict:
    """Op counts and the trip-count-weighted estimate of a compiled module's HLO text; the
    top kernels by weighted bytes ("heaviest_kernels")."""
    comps, entry = parse(text)
    if entry is None:
        return {"error": "no ENTRY computation found"}
    shapes = {c: {i["name"]: i["shape"] for i in ins} for c, ins in comps.items()}
    static_ops, kernel_ops = Counter(), Counter()
    out = {"instructions": sum(len(v) for v in comps.values()), "computations": len(comps),
           "kernels_static": 0, "kernels_dynamic": 0.0, "flops_est": 0.0,
           "transcendentals_est": 0.0, "bytes_est": 0.0, "while_loops": 0,
           "while_trip_counts": [], "while_unknown_trips": 0, "conditionals": 0}
    for ins in (i for v in comps.values() for i in v):
        static_ops[ins["opcode"]] += 1

    def walk(comp: str, mult: float, kernel_level: bool, seen: tuple):
        if comp not in comps or comp in seen:
            return
        seen = seen + (comp,)
        for ins in comps[comp]:
            op = ins["opcode"]
            f, t = _flops(ins, shapes[comp])
            out["flops_est"] += mult * f
            out["transcendentals_est"] += mult * t
            if kernel_level and op not in _NOT_KERNELS:
                out["kernels_static"] += 1
                out["kernels_dynamic"] += mult
                kernel_ops[op] += 1
                io = _bytes(ins["shape"]) + sum(_bytes(shapes[comp].get(o, ""))
                                                for o in ins["operands"])
                out["bytes_est"] += mult * io
                where = re.search(r'op_name="([^"]*)"', ins["attrs"])
                footprints.append((io, mult))
                heavy.append((mult * io, op, ins["shape"].split("{")[0][:60],
                              where.group(1)[-90:] if where else ins["name"]))
            if op == "while":
                out["while_loops"] += 1
                trip = ins["trip"]
                out["while_trip_counts"].append(trip)
                out["while_unknown_trips"] += trip is None
                for _, target in ins["calls"]:
                    walk(target, mult * (trip or 1), kernel_level, seen)
            elif op == "conditional":
                out["conditionals"] += 1
                for _, target in ins["calls"]:
                    walk(target, mult, kernel_level, seen)
            elif op == "fusion":
                for _, target in ins["calls"]:
                    walk(target, mult, False, seen)
            elif op == "call":
                for _, target in ins["calls"]:
                    walk(target, mult, kernel_level, seen)
            # to_apply (reduce, sort, scatter comparators): per element, not counted

    heavy, footprints = [], []
    walk(entry, 1.0, True, ())
    big = Counter()
    for io, mult in footprints:
        big[io] += mult
    out["kernel_footprints"] = sorted(([io, m] for io, m in big.items()), reverse=True)
    heavy.sort(key=lambda x: -x[0])
    out["heaviest_kernels"] = [{"bytes": b, "opcode": op, "shape": sh, "op_name": nm}
                               for b, op, sh, nm in heavy[:top]]
    out["ops"] = {k: static_ops[k] for k in ("fusion", "while", "conditional", "sort", "gather",
                                             "scatter", "dot", "custom-call", "reduce",
                                             "dynamic-slice", "dynamic-update-slice", "copy",
                                             "transpose", "concatenate") if static_ops[k]}
    out["kernel_ops"] = dict(kernel_ops.most_common(12))
    return out


def cache_resident_fraction(stats: dict, cache_bytes: float) -> float:
    """Share of bytes_est in kernels whose own footprint (operands + output of one execution)
    fits in cache_bytes: the bytes that a cache of that size could serve (an upper bound)."""
    total = sum(io * m for io, m in stats.get("kernel_footprints", []))
    fits = sum(io * m for io, m in stats.get("kernel_footprints", []) if io <= cache_bytes)
    return fits / total if total else 0.0
