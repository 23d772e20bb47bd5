"""``msg_tools echo --filter EXPR``: ``ros2 topic echo --filter``, without evaluating user text.

ros2cli compiles the expression with Python's ``eval``; here it is parsed with :mod:`ast` and
only a small, side-effect-free subset is evaluated, over the message ``m``:

* literals (numbers, strings, booleans, ``None``, tuples and lists of them);
* fields: ``m.header.stamp.sec``, ``m.position[0]``, ``m.name[-1]``, ``m.data[:3]``;
* comparisons (``== != < <= > >=``, chained, ``in``, ``not in``, ``is``, ``is not``),
  ``and``/``or``/``not``, ``+ - * / // % **``, unary ``-``/``+``, ``x if c else y``;
* the functions ``abs``, ``len``, ``min``, ``max``, ``round``, ``int``, ``float``, ``str``,
  ``bool``, ``any``, ``all``, ``sum``, and the string methods ``startswith``, ``endswith``,
  ``lower``, ``upper``, ``strip``, ``count``, ``find``.

Nothing else parses: no other names, no imports, no attribute that starts with ``_``, no
comprehension, lambda or assignment. A field the message type does not have is an error before
the first message (:meth:`MessageFilter.check`); a message on which the expression cannot be
evaluated (an index past the end of a list) does not match, and is counted.
"""

from __future__ import annotations

import ast
import operator
from collections.abc import Callable
from typing import Any

from msg_tools.errors import BagError

__all__ = ["FilterError", "MessageFilter"]


class FilterError(BagError, ValueError):
    """The filter expression is not of the allowed subset, or names a field the message lacks."""


_COMPARE: dict[type, Callable[[Any, Any], bool]] = {
    ast.Eq: operator.eq,
    ast.NotEq: operator.ne,
    ast.Lt: operator.lt,
    ast.LtE: operator.le,
    ast.Gt: operator.gt,
    ast.GtE: operator.ge,
    ast.In: lambda a, b: a in b,
    ast.NotIn: lambda a, b: a not in b,
    ast.Is: operator.is_,
    ast.IsNot: operator.is_not,
}
_BINARY: dict[type, Callable[[Any, Any], Any]] = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.FloorDiv: operator.floordiv,
    ast.Mod: operator.mod,
    ast.Pow: operator.pow,
}
_UNARY: dict[type, Callable[[Any], Any]] = {ast.USub: operator.neg, ast.UAdd: operator.pos, ast.Not: operator.not_}
_FUNCTIONS: dict[str, Callable[..., Any]] = {
    f.__name__: f for f in (abs, len, min, max, round, int, float, str, bool, any, all, sum)
}
_STRING_METHODS = frozenset({"startswith", "endswith", "lower", "upper", "strip", "count", "find"})
_MAX_POWER = 1000  # 2 ** 10**9 would take the process's memory: exponents stay small
#: What evaluating the expression on one message may raise without the expression being wrong.
_RUNTIME_ERRORS = (IndexError, KeyError, TypeError, ValueError, ZeroDivisionError, OverflowError)


class _UnknownFieldError(Exception):
    """The message has no field of this name (an error of the expression, not of one message)."""


class MessageFilter:
    """A parsed ``--filter`` expression; ``flt(msg)`` is True when ``msg`` matches.

    Raises (at construction):
        FilterError: a syntax error or a construct outside the subset (the message says which).
    """

    def __init__(self, text: str) -> None:
        self.text = text
        self.failures = 0
        self.first_failure = ""
        try:
            self._tree = ast.parse(text.strip(), mode="eval").body
        except SyntaxError as exc:
            raise FilterError(f"--filter {text!r}: not an expression ({exc.msg})") from None
        self._validate(self._tree)

    def check(self, msg: Any) -> None:
        """Raise FilterError if the expression names a field the message type lacks (tried on
        ``msg``, e.g. a default-constructed message; other errors there do not count)."""
        try:
            self._eval(self._tree, msg)
        except _UnknownFieldError as exc:
            raise FilterError(f"--filter {self.text!r}: {exc}") from None
        except _RUNTIME_ERRORS:
            pass

    def __call__(self, msg: Any) -> bool:
        try:
            return bool(self._eval(self._tree, msg))
        except _UnknownFieldError as exc:
            raise FilterError(f"--filter {self.text!r}: {exc}") from None
        except _RUNTIME_ERRORS as exc:
            self.failures += 1
            self.first_failure = self.first_failure or f"{type(exc).__name__}: {exc}"
            return False

    # -- parsing ---------------------------------------------------------------------------
    def _validate(self, node: ast.AST) -> None:
        allowed = (
            ast.Constant,
            ast.Name,
            ast.Attribute,
            ast.Subscript,
            ast.Slice,
            ast.Compare,
            ast.BoolOp,
            ast.BinOp,
            ast.UnaryOp,
            ast.IfExp,
            ast.Call,
            ast.Tuple,
            ast.List,
            ast.Load,
            ast.And,
            ast.Or,
            *_COMPARE,
            *_BINARY,
            *_UNARY,
        )
        for child in ast.walk(node):
            if not isinstance(child, allowed):
                raise FilterError(f"--filter {self.text!r}: {type(child).__name__} is not allowed in a filter")
            if isinstance(child, ast.Name) and child.id != "m" and child.id not in _FUNCTIONS:
                raise FilterError(f"--filter {self.text!r}: unknown name {child.id!r} (the message is m)")
            if isinstance(child, ast.Attribute) and child.attr.startswith("_"):
                raise FilterError(f"--filter {self.text!r}: attribute {child.attr!r} is not allowed")
            if isinstance(child, ast.Call) and (child.keywords or not self._callable(child.func)):
                raise FilterError(f"--filter {self.text!r}: only {', '.join(_FUNCTIONS)} and string methods")
            if isinstance(child, ast.Name) and child.id in _FUNCTIONS and not self._is_called(node, child):
                raise FilterError(f"--filter {self.text!r}: {child.id} must be called")

    @staticmethod
    def _callable(func: ast.expr) -> bool:
        return (isinstance(func, ast.Name) and func.id in _FUNCTIONS) or (
            isinstance(func, ast.Attribute) and func.attr in _STRING_METHODS
        )

    @staticmethod
    def _is_called(root: ast.AST, name: ast.Name) -> bool:
        return any(isinstance(n, ast.Call) and n.func is name for n in ast.walk(root))

    # -- evaluation ------------------------------------------------------------------------
    def _eval(self, node: ast.AST, m: Any) -> Any:
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.Name):
            return m  # validated: the only free name is m (functions appear only as callees)
        if isinstance(node, ast.Attribute):
            return self._field(self._eval(node.value, m), node.attr)
        if isinstance(node, ast.Subscript):
            return self._eval(node.value, m)[self._eval(node.slice, m)]
        if isinstance(node, ast.Slice):
            parts = (node.lower, node.upper, node.step)
            return slice(*(None if p is None else self._eval(p, m) for p in parts))
        if isinstance(node, ast.Tuple | ast.List):
            return tuple(self._eval(e, m) for e in node.elts)
        if isinstance(node, ast.Compare):
            left = self._eval(node.left, m)
            for op, comparator in zip(node.ops, node.comparators, strict=True):
                right = self._eval(comparator, m)
                if not _COMPARE[type(op)](left, right):
                    return False
                left = right
            return True
        if isinstance(node, ast.BoolOp):
            values = (self._eval(v, m) for v in node.values)
            return all(values) if isinstance(node.op, ast.And) else any(values)
        if isinstance(node, ast.BinOp):
            left, right = self._eval(node.left, m), self._eval(node.right, m)
            if isinstance(node.op, ast.Pow) and isinstance(right, int | float) and abs(right) > _MAX_POWER:
                raise OverflowError(f"exponent {right} too large")
            if isinstance(node.op, ast.Mult) and (isinstance(left, str | tuple) or isinstance(right, str | tuple)):
                raise TypeError("no repetition of strings or sequences in a filter")
            return _BINARY[type(node.op)](left, right)
        if isinstance(node, ast.UnaryOp):
            return _UNARY[type(node.op)](self._eval(node.operand, m))
        if isinstance(node, ast.IfExp):
            return self._eval(node.body if self._eval(node.test, m) else node.orelse, m)
        if isinstance(node, ast.Call):
            args = [self._eval(a, m) for a in node.args]
            if isinstance(node.func, ast.Name):
                return _FUNCTIONS[node.func.id](*args)
            target = self._eval(node.func.value, m)  # a string method (validated)
            if not isinstance(target, str):
                raise TypeError(f"{node.func.attr}() is a string method, called on a {type(target).__name__}")
            return getattr(target, node.func.attr)(*args)
        raise FilterError(f"--filter {self.text!r}: {type(node).__name__} is not allowed")  # unreachable

    @staticmethod
    def _field(value: Any, name: str) -> Any:
        """A message field (nothing else has attributes here)."""
        fields = value.get_fields_and_field_types() if hasattr(value, "get_fields_and_field_types") else None
        if fields is None:
            raise TypeError(f"{type(value).__name__} has no field {name!r}")
        if name not in fields:
            raise _UnknownFieldError(f"{type(value).__name__} has no field {name!r} (its fields: {', '.join(fields)})")
        return getattr(value, name)
