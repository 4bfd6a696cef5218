"""Symbolic expressions compiled to vectorized numpy, for the symbolic fast path.

:func:`CompileExpressions` turns Drake ``Expression`` objects (a model's ``M(q)``, ``c(q, v)`` or
``xdot = f(x) + g(x) u`` and their symbolic Jacobians) into one Python function evaluating all of
them at ``K`` samples at once: a straight-line program with one temporary per distinct operation
(common subexpressions computed once), generated as source text and compiled with ``exec``.  The
same program on Python floats serves single samples.
"""

import math
import re

import numpy as np
from pydrake.symbolic import Expression, ExpressionKind

__all__ = ["CompileExpressions"]

_UNARY = {
    ExpressionKind.Sin: "np.sin", ExpressionKind.Cos: "np.cos", ExpressionKind.Tan: "np.tan",
    ExpressionKind.Asin: "np.arcsin", ExpressionKind.Acos: "np.arccos",
    ExpressionKind.Atan: "np.arctan", ExpressionKind.Exp: "np.exp", ExpressionKind.Log: "np.log",
    ExpressionKind.Sqrt: "np.sqrt", ExpressionKind.Abs: "np.abs", ExpressionKind.Sinh: "np.sinh",
    ExpressionKind.Cosh: "np.cosh", ExpressionKind.Tanh: "np.tanh",
    ExpressionKind.Ceil: "np.ceil", ExpressionKind.Floor: "np.floor",
}
_BINARY = {
    ExpressionKind.Atan2: "np.arctan2", ExpressionKind.Min: "np.minimum",
    ExpressionKind.Max: "np.maximum",
}
_MAX_LINES = 200_000
_STACK_LIMIT = 200
_TOKEN = re.compile(r"\bt\d+\b")
_NAME = re.compile(r"t\d+|X\[\d+\]")
_CONSTANT = re.compile(r"-?\d+(\.\d*)?(e[-+]?\d+)?")
_GROUPED = re.compile(r"    out\[\[([\d, ]+)\]\] = (.+)")
_SCALAR_NAMES = {
    "np.sin": "math.sin", "np.cos": "math.cos", "np.tan": "math.tan", "np.arcsin": "math.asin",
    "np.arccos": "math.acos", "np.arctan": "math.atan", "np.exp": "math.exp", "np.log": "math.log",
    "np.sqrt": "math.sqrt", "np.abs": "abs", "np.sinh": "math.sinh", "np.cosh": "math.cosh",
    "np.tanh": "math.tanh", "np.ceil": "math.ceil", "np.floor": "math.floor",
    "np.arctan2": "math.atan2", "np.minimum": "_fmin", "np.maximum": "_fmax",
    "np.power": "math.pow",
}
_SCALAR_RE = re.compile(r"\bnp\.[a-z0-9]+\b")


def CompileExpressions(expressions, variables):
    """Compile symbolic expressions into one vectorized numpy function.

    Common subexpressions are computed once (structurally: two nodes with the same operation on
    the same operands share one temporary).

    Parameters
    ----------
    expressions : sequence of pydrake.symbolic.Expression or float
    variables : sequence of pydrake.symbolic.Variable
        The arguments, in order.

    Returns
    -------
    callable
        ``f(X)`` with ``X (len(variables), K)`` float, returning ``(len(expressions), K)``.

    Raises
    ------
    ValueError
        An operation without a numpy equivalent (if-then-else, uninterpreted functions), a free
        variable not in ``variables``, or an expression too large to compile.
    """
    index = {v.get_id(): i for i, v in enumerate(variables)}
    lines, outs = _Emit(expressions, index)
    return _Build(_Program(lines, outs), len(outs))


def _Emit(expressions, index):
    """``(lines, outs)``: the ``(name, code)`` of each distinct operation, the code of each output."""
    lines = []
    memo = {}

    def emit(e, depth):
        if not isinstance(e, Expression):
            return repr(float(e))
        kind = e.get_kind()
        if kind == ExpressionKind.Constant:
            return repr(float(e.Evaluate()))
        if kind == ExpressionKind.Var:
            var = e.Unapply()[1][0]
            if var.get_id() not in index:
                raise ValueError(f"free variable {var} in a symbolic expression")
            return f"X[{index[var.get_id()]}]"
        if depth > _STACK_LIMIT:
            raise ValueError("symbolic expression too deep to compile")
        _, args = e.Unapply()
        code, is_operation = _Code(kind, args, lambda a: emit(a, depth + 1), op)
        return op(code) if is_operation else code

    def op(code):
        if code in memo:
            return memo[code]
        if len(lines) > _MAX_LINES:
            raise ValueError("symbolic expressions too large to compile")
        name = f"t{len(lines)}"
        lines.append((name, code))
        memo[code] = name
        return name

    outs = [emit(e, 0) for e in expressions]
    return lines, outs


def _IsName(code):
    """Whether ``code`` is a temporary ``tN`` or an argument ``X[i]``."""
    return bool(_NAME.fullmatch(code))


def _IsNegated(code):
    """Whether ``code`` is the negation ``-tN`` / ``-X[i]`` of a name."""
    return code.startswith("-") and _IsName(code[1:])


def _Code(kind, args, sub, emit_op):
    """``(code, is_operation)`` of one node with operands ``args`` (``sub`` emits an operand,
    ``emit_op(code)`` an operation of its own, returning its name)."""

    def arg(a):  # an operand; a negated name in parentheses (``-t5 ** 2.0`` is ``-(t5 ** 2)``)
        code = sub(a)
        return f"({code})" if _IsNegated(code) else code

    if kind == ExpressionKind.Add:
        terms = [sub(a) for a in args]
        terms = [t for t in terms if t != "0.0"] or ["0.0"]  # Drake's constant term
        if len(terms) == 1:
            return terms[0], False
        # a negated operand ``-t5`` (a product with the factor -1, see below) is subtracted:
        # ``a - b`` is exactly ``a + (-b)``, one numpy operation fewer, in the same order
        code = terms[0] + "".join(" - " + t[1:] if _IsNegated(t) else " + " + t
                                  for t in terms[1:])
        return "(" + code + ")", True
    if kind == ExpressionKind.Mul:
        factors = [arg(a) for a in args]
        negate = False
        if len(factors) > 1 and factors[0] in ("1.0", "-1.0"):
            negate = factors[0] == "-1.0"
            factors = factors[1:]
        code = factors[0] if len(factors) == 1 else emit_op("(" + " * ".join(factors) + ")")
        if not negate:
            return code, False
        if _IsName(code):  # the product is shared; its negation is folded into the parent
            return "-" + code, False
        return "(-" + code + ")", True
    if kind == ExpressionKind.Div:
        return f"({arg(args[0])} / {arg(args[1])})", True
    if kind == ExpressionKind.Pow:
        base = arg(args[0])
        ex = args[1]
        if not isinstance(ex, Expression) or ex.get_kind() == ExpressionKind.Constant:
            p = float(ex if not isinstance(ex, Expression) else ex.Evaluate())
            return (f"({base} * {base})" if p == 2.0 else f"({base} ** {p!r})"), True
        return f"np.power({base}, {arg(ex)})", True
    if kind in _UNARY:
        return f"{_UNARY[kind]}({sub(args[0])})", True
    if kind in _BINARY:
        return f"{_BINARY[kind]}({sub(args[0])}, {sub(args[1])})", True
    raise ValueError(f"no vectorized form for the symbolic operation {kind}")


def _Program(lines, outs):
    """The body lines of the vectorized function of ``X``."""
    # Each output is stored as soon as it is computed and every temporary is deleted after its
    # last use: the working set stays small (the arrays are reused by numpy's allocator) instead
    # of keeping every intermediate array of length K alive until the end.
    last = {}
    for j, (_, code) in enumerate(lines):
        for ref in _TOKEN.findall(code):
            last[ref] = j
    stores = {}
    late = []
    for i, o in enumerate(outs):
        name = o[1:] if _IsNegated(o) else o
        if name.startswith("t") and name[1:].isdigit():  # stored as soon as it is computed
            stores.setdefault(name, []).append((i, o))
        else:
            late.append((i, o))
    body = ["    K = X.shape[1]", f"    out = np.empty(({len(outs)}, K))"]
    for j, (name, code) in enumerate(lines):
        body.append(f"    {name} = {code}")
        body.extend(f"    out[{i}] = {o}" for i, o in stores.get(name, ()))
        dead = [ref for ref in sorted(set(_TOKEN.findall(code))) if last[ref] == j]
        if name not in last:
            dead.append(name)
        if dead:
            body.append("    del " + ", ".join(dead))
    constant = {}  # outputs that are constants (zeros of a Jacobian), one store per value
    for i, o in late:
        if _CONSTANT.fullmatch(o):
            constant.setdefault(o, []).append(i)
        else:
            body.append(f"    out[{i}] = {o}")
    body.extend(f"    out[{idx}] = {o}" if len(idx) > 1 else f"    out[{idx[0]}] = {o}"
                for o, idx in constant.items())
    return body


def _Build(body, num_outputs):
    """Compile ``body`` into ``f(X)``: vectorized, or on Python floats for one sample."""
    src = "def _f(X):\n" + "\n".join(body) + "\n    return out\n"
    # The same program on Python floats for one sample (equilibria, start points): a numpy
    # operation on a length-1 array costs far more than a float operation.
    scalar = ["    X = X[:, 0].tolist()", f"    out = [0.0] * {num_outputs}"]
    for line in body[2:]:
        grouped = _GROUPED.fullmatch(line)
        if grouped:  # out[[i, j, ...]] = c: one store per index on a list
            scalar.extend(f"    out[{i}] = {grouped.group(2)}"
                          for i in grouped.group(1).split(", "))
        else:
            scalar.append(line)
    src_1 = "def _f1(X):\n" + "\n".join(_ToScalar(line) for line in scalar) + "\n    return out\n"
    namespace = {"np": np, "math": math, "_fmin": _FMin, "_fmax": _FMax}
    exec(compile(src, "<drake_stableinv symbolic>", "exec"), namespace)  # noqa: S102
    exec(compile(src_1, "<drake_stableinv symbolic, one sample>", "exec"), namespace)  # noqa: S102
    vectorized, one = namespace["_f"], namespace["_f1"]

    def f(X):
        if X.shape[1] == 1:
            # math raises where numpy returns inf / nan (log(0), 1/0, sqrt(-1), overflow), and
            # a negative float to a fractional power is complex: numpy's semantics then
            try:
                return np.array(one(X), dtype=float)[:, None]
            except (ArithmeticError, ValueError, TypeError):
                pass
        return vectorized(X)

    return f


def _ToScalar(line):
    """``line`` with numpy functions replaced by their ``math`` equivalents."""
    return _SCALAR_RE.sub(lambda mt: _SCALAR_NAMES[mt.group(0)], line)


def _FMin(a, b):
    """``np.minimum`` on floats (NaN from either argument propagates; Python's min does not)."""
    return a if (a <= b or a != a) else b


def _FMax(a, b):
    """``np.maximum`` on floats."""
    return a if (a >= b or a != a) else b


#: Most nodes of the expression trees (shared subexpressions counted each time) a symbolic
#: fast path differentiates: Drake's symbolic differentiation and the code generation walk the
#: tree, so expressions built by numeric code with heavy sharing (a Schur complement of a
#: symbolic matrix) can be exponentially larger than their DAG.
_MAX_TREE = 300_000


def _CheckTreeSize(expressions, limit=_MAX_TREE):
    """``ValueError`` when the expression trees of ``expressions`` have more than ``limit`` nodes
    (counted with an early exit)."""
    stack = [e for e in expressions if isinstance(e, Expression)]
    count = 0
    while stack:
        e = stack.pop()
        count += 1
        if count > limit:
            raise ValueError(
                f"symbolic expressions too large to differentiate and compile (more than {limit} "
                "tree nodes)")
        if e.get_kind() in (ExpressionKind.Constant, ExpressionKind.Var):
            continue
        stack.extend(a for a in e.Unapply()[1] if isinstance(a, Expression))


def _AsExpressions(values):
    """A flat object array of ``Expression`` (floats and variables converted)."""
    out = []
    for e in np.asarray(values, dtype=object).ravel():
        out.append(e if isinstance(e, Expression) else Expression(e))
    return np.array(out, dtype=object)
