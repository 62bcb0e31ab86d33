"""Conditions over live signals, one small grammar for a scenario's `when` and its checks.

    expr  := cmp (("and" | "or") cmp)*
    cmp   := sum (("<" | "<=" | ">" | ">=" | "==" | "!=") sum)?
    sum   := prod (("+" | "-") prod)*
    prod  := unary (("*" | " / ") unary)*
    unary := "-" unary | "abs(" expr ")" | "(" expr ")" | NUMBER | "QUANTITY" | SIGNAL

A SIGNAL is a key of the rig (below `hil/RIG/`) and a signal name: `sim/battery/state.SOC`,
`station/cycler/meas.V`; `sim/BINDING/error.S` is the binding's output minus its shadow model's
(`out - model`). A QUANTITY is a string in quotes with its unit (`"2 V"`, `'150 A'`), taken to SI
by pint; a bare number is SI. Division needs spaces around `/` (a slash joins a key's parts).

One parse serves both uses: a condition evaluated on the latest value of each signal while the
rig runs, and a check evaluated on whole columns of the recording (numpy arrays, element-wise).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hilmesh.errors import HilmeshError


class ExprError(HilmeshError):
    """An expression that cannot be parsed; the message says where."""


Ref = tuple[str, str]
"""A signal: (key below hil/RIG/, signal name)."""
Env = Callable[[str, str], Any]
"""The value (a number or an array) of one signal."""

_TOKEN = re.compile(
    r"\s*(?:(?P<num>\d+(?:\.\d*)?(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)"
    r"|(?P<q>\"[^\"]*\"|'[^']*')"
    r"|(?P<ref>[A-Za-z_][\w-]*(?:/[A-Za-z_][\w-]*)+\.[A-Za-z_]\w*)"
    r"|(?P<word>[A-Za-z_]\w*)"
    r"|(?P<op><=|>=|==|!=|[-+*/<>()]))"
)
COMPARE = ("<", "<=", ">", ">=", "==", "!=")


def quantity_si(text: str) -> tuple[float, str]:
    """A quantity string in SI, with its SI unit as pint writes it ("" when dimensionless)."""
    from hilmesh.configfile.check import registry as _registry

    try:
        q = _registry().Quantity(text).to_base_units()
    except Exception as exc:  # pint raises many kinds; all mean "not a quantity"
        raise ExprError(f"not a quantity: {text!r} ({exc})") from None
    unit = "" if q.dimensionless else f"{q.units:~}"
    return float(q.magnitude), unit


@dataclass(frozen=True)
class Node:
    """One node of a parsed expression: op and its operands (or a value or a signal)."""

    op: str
    args: tuple[Node, ...] = ()
    value: float = 0.0
    ref: Ref | None = None
    text: str = ""

    def refs(self) -> list[Ref]:
        """Every signal the expression reads, in order, each once."""
        out: list[Ref] = [self.ref] if self.ref is not None else []
        for a in self.args:
            out += [r for r in a.refs() if r not in out]
        return out

    def eval(self, env: Env) -> Any:
        """The value of the expression, element-wise over arrays."""
        if self.op == "num":
            return self.value
        if self.op == "ref":
            assert self.ref is not None
            return env(*self.ref)
        vals = [a.eval(env) for a in self.args]
        return _APPLY[self.op](*vals)


_APPLY: dict[str, Callable[..., Any]] = {
    "neg": np.negative,
    "abs": np.abs,
    "+": np.add,
    "-": np.subtract,
    "*": np.multiply,
    "/": np.divide,
    "<": np.less,
    "<=": np.less_equal,
    ">": np.greater,
    ">=": np.greater_equal,
    "==": np.equal,
    "!=": np.not_equal,
    "and": np.logical_and,
    "or": np.logical_or,
}


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens: list[tuple[str, str]] = []
        pos = 0
        while pos < len(text):
            if not text[pos:].strip():
                break
            m = _TOKEN.match(text, pos)
            if m is None or m.end() == pos:
                raise ExprError(f"cannot read {text[pos:].strip()[:20]!r} in {text!r}")
            kind = m.lastgroup or ""
            self.tokens.append((kind, m.group(kind)))
            pos = m.end()
        self.i = 0

    def peek(self) -> str:
        return self.tokens[self.i][1] if self.i < len(self.tokens) else ""

    def take(self) -> tuple[str, str]:
        if self.i >= len(self.tokens):
            raise ExprError(f"unexpected end of {self.text!r}")
        self.i += 1
        return self.tokens[self.i - 1]

    def expect(self, tok: str) -> None:
        got = self.take()[1]
        if got != tok:
            raise ExprError(f"expected {tok!r}, got {got!r} in {self.text!r}")

    def expr(self) -> Node:
        node = self.cmp()
        while self.peek() in ("and", "or"):
            op = self.take()[1]
            node = Node(op, (node, self.cmp()))
        return node

    def cmp(self) -> Node:
        node = self.sum()
        if self.peek() in COMPARE:
            op = self.take()[1]
            node = Node(op, (node, self.sum()))
        return node

    def sum(self) -> Node:
        node = self.prod()
        while self.peek() in ("+", "-"):
            op = self.take()[1]
            node = Node(op, (node, self.prod()))
        return node

    def prod(self) -> Node:
        node = self.unary()
        while self.peek() in ("*", "/"):
            op = self.take()[1]
            node = Node(op, (node, self.unary()))
        return node

    def unary(self) -> Node:
        kind, tok = self.take()
        if tok == "-":
            return Node("neg", (self.unary(),))
        if tok == "(":
            node = self.expr()
            self.expect(")")
            return node
        if kind == "word" and tok == "abs":
            self.expect("(")
            node = self.expr()
            self.expect(")")
            return Node("abs", (node,))
        if kind == "num":
            return Node("num", value=float(tok), text=tok)
        if kind == "q":
            value, _ = quantity_si(tok[1:-1])
            return Node("num", value=value, text=tok[1:-1])
        if kind == "ref":
            key, _, name = tok.rpartition(".")
            return Node("ref", ref=(key, name), text=tok)
        raise ExprError(f"unexpected {tok!r} in {self.text!r}")


def parse(text: str) -> Node:
    """The expression in `text`; ExprError (one line) when it is not one."""
    p = _Parser(text)
    if not p.tokens:
        raise ExprError("an empty expression")
    node = p.expr()
    if p.i != len(p.tokens):
        raise ExprError(f"unexpected {p.peek()!r} in {text!r}")
    return node


def check_units(node: Node, unit_of: Callable[[Ref], str]) -> str | None:
    """The SI unit of `node` (None: a bare number, fits any); ExprError when a sum or a
    comparison mixes dimensions (`SOC < "2 V"`)."""
    if node.op == "num":
        return quantity_si(node.text)[1] if node.text and not _is_number(node.text) else None
    if node.op == "ref":
        assert node.ref is not None
        return quantity_si(f"1 {unit_of(node.ref)}")[1]
    units = [check_units(a, unit_of) for a in node.args]
    if node.op in ("neg", "abs"):
        return units[0]
    if node.op in ("*", "/"):
        if any(u is None for u in units):
            return next((u for u in units if u is not None), None)
        a, b = (f"({u or 1})" for u in units)
        return quantity_si(f"1 {a}{node.op}{b}")[1]
    known = [u for u in units if u is not None]
    if len(known) == 2 and known[0] != known[1]:
        pairs = zip(node.args, units, strict=True)
        sides = " and ".join(f"{a.text or a.op} [{u or '1'}]" for a, u in pairs)
        raise ExprError(f"{node.op!r} between different units: {sides}")
    if node.op in COMPARE or node.op in ("and", "or"):
        return ""
    return known[0] if known else None


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def is_condition(node: Node) -> bool:
    """Whether the expression is true or false (a comparison or a combination of them)."""
    return node.op in COMPARE or node.op in ("and", "or")
