"""The batched env's formulas compiled for its configuration and path: traced once on arrays, run straight-line.

The batched env calls the same functions as the single env on (N,) arrays.  At N = 256 its
step costs little in arithmetic and much in the calls around it: the Python of some forty
functions (the frame, its t(s), the curve, the errors, Eq. 9, Eq. 4, the cost, the motion,
the info) and, in each of some two hundred NumPy operations, the conversion of a Python
float operand into an array and a new array for every temporary (docs/benchmarks.md, "The
fifth pass").

:func:`compile_batched` runs one of those functions once on *traced arrays*: each holds a
real array (so its shape and dtype are known, and every operation computes its real result)
and the name of the generated code's variable; their operators, NumPy's ufunc and array
function protocols and a recording namespace write down every NumPy operation the function
makes, in its order.  What they wrote down becomes one Python function of the stage's
inputs, with the configuration's numbers as constants, a Python float operand of a float64
array as a 0-d float64 array (the same IEEE operation: a float64 scalar either way), and a
temporary that is neither returned nor shared written into one of the function's buffers
(:func:`_buffered`).  The same NumPy operations on the same values, so the same arrays bit
for bit (``tests/test_batched_kernel.py`` steps the compiled batched env beside its
uncompiled copy; ``tests/test_vector_env.py`` checks it against the single env).

What needs a value (a test on an array, a reduction to a number, writing into an array the
trace did not make) raises :class:`~omr_gym.kernel.Untraceable`, and the stage is its own
function.  The compiled code is for arrays of the traced shape: the batched env runs it when
one path serves every sub-env, and its own functions on a part of them.
"""

from __future__ import annotations

import functools
import itertools
import operator
import re
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from omr_gym.backend import NUMPY, Namespace, new_named
from omr_gym.closed_loop import episode_end
from omr_gym.config import EnvConfig
from omr_gym.control_law import max_feasible_speed
from omr_gym.cost import stage_cost
from omr_gym.dynamics import LawEvaluation, SaturationFn, State, advance, evaluate_law, ideal_drive
from omr_gym.info import step_info
from omr_gym.kernel import Untraceable, _unpacking, constant_name, traced_path
from omr_gym.observation import observe
from omr_gym.paths import Path

__all__ = ["batched_law", "batched_step", "compile_batched"]

_FLOAT64 = np.dtype(float)

#: NumPy functions whose result is a property of the arrays' shapes, not of their values.
_STATIC = frozenset({np.shape, np.ndim, np.size})


class _Tape:
    """The operations of one run of a traced function."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self.count = 0
        self.constants: dict[str, Any] = {}
        self._numbers: dict[str, str] = {}  # repr of a float -> the name of its 0-d array
        self.arrays: dict[str, _Arr] = {}  # name -> the traced array it was made as
        self.ufuncs: dict[str, tuple[str, list[str]]] = {}  # name -> its ufunc and operands, where one made it
        self.stacks: dict[str, list[str]] = {}  # name -> the columns of a stack of (N,) float64 arrays

    def new(self, expression: str, value: Any) -> _Arr:
        name = f"v{self.count}"
        self.count += 1
        self.lines.append(f"{name} = {expression}")
        out = self.arrays[name] = _Arr(self, name, value)
        return out

    def made_by(self, out: Any, ufunc: np.ufunc, operands: list[str]) -> Any:
        """Note that the ufunc ``ufunc`` of ``operands`` made ``out`` (it may then write into a buffer)."""
        if isinstance(out, _Arr):
            self.ufuncs[out.name] = (self.constant(ufunc), operands)
        return out

    def constant(self, value: Any) -> str:
        return constant_name(self.constants, value)

    def number(self, value: float) -> str:
        """A float as a 0-d float64 array: a ufunc converts a Python float operand at every call (~0.3 us)."""
        key = repr(value)
        if key not in self._numbers:
            self._numbers[key] = self.constant(np.array(value))
        return self._numbers[key]

    def operand(self, value: Any, wide: bool = False) -> str:
        """``value`` as the generated code writes it (``wide``: a float beside float64 arrays, as a 0-d array)."""
        if isinstance(value, _Arr):
            if value.tape is not self:
                raise Untraceable("a traced array of another trace")
            return value.name
        if type(value) is float:
            if wide:
                return self.number(value)
            return f"({value!r})" if np.isfinite(value) else self.constant(value)
        if type(value) in (int, bool) or value is None:
            return f"({value!r})"
        if value is Ellipsis:
            return "..."
        if type(value) is slice:
            return f"slice({self.operand(value.start)}, {self.operand(value.stop)}, {self.operand(value.step)})"
        if type(value) is tuple:
            return "(" + "".join(self.operand(v) + ", " for v in value) + ")"
        if type(value) is list:
            return "[" + ", ".join(self.operand(v) for v in value) + "]"
        return self.constant(value)

    def call(self, function: Any, args: Sequence[Any], kwargs: dict[str, Any], result: Any, wide: bool = False) -> Any:
        """Record ``function(*args, **kwargs)``, whose real result is ``result``."""
        written = [self.operand(a, wide) for a in args] + [f"{k}={self.operand(v)}" for k, v in kwargs.items()]
        head = function if isinstance(function, str) else self.constant(function)
        return self._result(f"{head}({', '.join(written)})", result, [*args, *kwargs.values()])

    def _result(self, expression: str, result: Any, arguments: Sequence[Any]) -> Any:
        """The traced array of a recorded result; a tuple of them for a tuple of arrays."""
        if isinstance(result, np.ndarray | tuple):
            out = self.new(expression, result)
            parts = [result] if isinstance(result, np.ndarray) else [r for r in result if isinstance(r, np.ndarray)]
            for a in _arrays(arguments):  # a result sharing memory with an argument: neither is written into
                if any(np.may_share_memory(r, a.value) for r in parts if isinstance(a.value, np.ndarray)):
                    a.viewed = out.viewed = True
                    out.borrowed = out.borrowed or a.borrowed
            if type(result) is tuple:
                return tuple(out[k] for k in range(len(result)))
            return out
        raise Untraceable(f"the traced code needs a value: {expression} is {type(result).__name__}")


def _arrays(values: Any) -> Iterator[_Arr]:
    for v in values:
        if isinstance(v, _Arr):
            yield v
        elif type(v) in (tuple, list):
            yield from _arrays(v)


def _lent(arguments: Sequence[Any], result: Any) -> Any:
    """A kept call's ``result``; its arguments marked shared: it may return them, or views of them, on other values."""
    lent = list(_arrays(arguments))
    for a in lent:
        a.viewed = True
    if any(a.borrowed for a in lent):
        for r in _arrays([result]):
            r.borrowed = True
    return result


def _value(x: Any) -> Any:
    """The real value of a traced array (inside tuples, lists and dicts too)."""
    if isinstance(x, _Arr):
        return x.value
    if type(x) in (tuple, list):
        return type(x)(_value(v) for v in x)
    if type(x) is dict:
        return {k: _value(v) for k, v in x.items()}
    return x


def _wide(values: Sequence[Any]) -> bool:
    """Whether the arrays among ``values`` are all float64 (a float operand may then be a 0-d float64 array)."""
    arrays = [v.value if isinstance(v, _Arr) else v for v in values if isinstance(v, _Arr | np.ndarray)]
    return bool(arrays) and all(isinstance(a, np.ndarray) and a.dtype == _FLOAT64 for a in arrays)


def _binary(symbol: str, ufunc: np.ufunc, reflected: bool = False) -> Callable[[_Arr, Any], Any]:
    """An operator of traced arrays: ``symbol`` in the code, the ufunc ``ufunc`` (the operator's, on arrays)."""
    function = getattr(operator, _OPERATORS[symbol])

    def operation(self: _Arr, other: Any) -> Any:
        left, right = (other, self) if reflected else (self, other)
        result = function(_value(left), _value(right))
        tape = self.tape
        wide = symbol != "**" and _wide([self])  # a power keeps its literal exponent (NumPy's x * x for 2)
        operands = [tape.operand(left, wide), tape.operand(right, wide)]
        out = tape._result(f"{operands[0]} {symbol} {operands[1]}", result, [self, other])
        return out if symbol == "**" else tape.made_by(out, ufunc, operands)  # (** of 2 is NumPy's square)

    return operation


_OPERATORS = {
    "+": "add", "-": "sub", "*": "mul", "/": "truediv", "**": "pow", "&": "and_", "|": "or_",
    "<": "lt", "<=": "le", ">": "gt", ">=": "ge", "==": "eq", "!=": "ne",
}  # fmt: skip


def _method(name: str) -> Callable[..., Any]:
    def method(self: _Arr, *args: Any, **kwargs: Any) -> Any:
        result = getattr(self.value, name)(*_value(list(args)), **_value(kwargs))
        return self.tape.call(f"{self.name}.{name}", args, kwargs, result)

    return method


class _Arr:
    """An array of the traced function: its real value, and the name of the generated code's variable."""

    __slots__ = ("borrowed", "name", "tape", "value", "viewed")
    __hash__ = None  # type: ignore[assignment]

    def __init__(self, tape: _Tape, name: str, value: Any, viewed: bool = False, borrowed: bool = False) -> None:
        self.tape, self.name, self.value, self.viewed = tape, name, value, viewed
        self.borrowed = borrowed  # (memory of) an input the caller lends: returned only as a copy

    __add__, __radd__ = _binary("+", np.add), _binary("+", np.add, True)
    __sub__, __rsub__ = _binary("-", np.subtract), _binary("-", np.subtract, True)
    __mul__, __rmul__ = _binary("*", np.multiply), _binary("*", np.multiply, True)
    __truediv__, __rtruediv__ = _binary("/", np.true_divide), _binary("/", np.true_divide, True)
    __pow__, __rpow__ = _binary("**", np.power), _binary("**", np.power, True)
    __and__, __rand__ = _binary("&", np.bitwise_and), _binary("&", np.bitwise_and, True)
    __or__, __ror__ = _binary("|", np.bitwise_or), _binary("|", np.bitwise_or, True)
    __lt__, __le__ = _binary("<", np.less), _binary("<=", np.less_equal)
    __gt__, __ge__ = _binary(">", np.greater), _binary(">=", np.greater_equal)
    __eq__, __ne__ = _binary("==", np.equal), _binary("!=", np.not_equal)

    def __neg__(self) -> Any:
        return np.negative(self)

    def __invert__(self) -> Any:
        return np.invert(self)

    def __abs__(self) -> Any:
        return np.absolute(self)

    def __getitem__(self, index: Any) -> Any:
        self.viewed = True  # a view: the array is not written into after this
        out = self.tape.new(f"{self.name}[{self.tape.operand(index)}]", self.value[_value(index)])
        out.viewed, out.borrowed = True, self.borrowed
        return out

    def __len__(self) -> int:
        return len(self.value)

    def __iter__(self) -> Iterator[Any]:
        return (self[k] for k in range(len(self.value)))

    @property
    def shape(self) -> tuple[int, ...]:
        return self.value.shape

    @property
    def ndim(self) -> int:
        return self.value.ndim

    @property
    def dtype(self) -> np.dtype:
        return self.value.dtype

    astype, copy, reshape, take = _method("astype"), _method("copy"), _method("reshape"), _method("take")

    def __array_ufunc__(self, ufunc: np.ufunc, method: str, *inputs: Any, **kwargs: Any) -> Any:
        tape = self.tape
        out = kwargs.pop("out", None)
        result = getattr(ufunc, method)(*_value(list(inputs)), **_value(kwargs))
        head = tape.constant(ufunc) if method == "__call__" else f"{tape.constant(ufunc)}.{method}"
        wide = _wide(inputs)
        traced = tape.call(head, inputs, kwargs, result, wide)
        if method == "__call__" and not kwargs:
            tape.made_by(traced, ufunc, [tape.operand(x, wide) for x in inputs])
        if out is None:
            return traced
        # Written into ``out``: recorded as a new array, which the formula's ``out`` now names.
        (target,) = out if len(out) == 1 else (None,)
        if not isinstance(target, _Arr) or target.viewed:  # (an input is the caller's: marked viewed)
            raise Untraceable(f"{ufunc.__name__} writes into an array the trace did not make")
        if not isinstance(result, np.ndarray) or (result.dtype, result.shape) != (target.dtype, target.shape):
            raise Untraceable(f"{ufunc.__name__} writes a result of another type into out")
        target.name, target.value = traced.name, traced.value
        tape.arrays[traced.name] = target  # (what later code does with it is marked on the array it holds)
        return target

    def __array_function__(self, func: Any, types: Any, args: Any, kwargs: Any) -> Any:
        if func in _STATIC:
            return func(*_value(list(args)), **_value(kwargs))
        result = func(*_value(list(args)), **_value(kwargs))
        return self.tape.call(func, args, kwargs, result)

    def _refuse(self, *args: Any) -> Any:
        raise Untraceable(f"the traced code needs the values of {self.name}")

    __bool__ = __float__ = __int__ = __index__ = __array__ = __setitem__ = _refuse


def _namespace(tape: _Tape) -> Namespace:
    """:data:`~omr_gym.backend.NUMPY`, recorded: its ufuncs and array functions run on traced arrays as they are."""

    def kept(function: Callable[..., Any]) -> Callable[..., Any]:  # a function the code calls, kept a call
        def record(*args: Any) -> Any:
            return _lent(args, tape.call(function, args, {}, function(*_value(list(args)))))

        return record

    def lookup(function: Callable[[Any, Namespace], Any], s: Any) -> Any:  # function(s, NUMPY), kept a call
        return _lent([s], tape.call(function, [s, NUMPY], {}, function(_value(s), NUMPY)))

    def stack(values: Any) -> Any:  # NUMPY's: (N,) arrays as the columns of a new (N, k) array
        result = NUMPY.stack(_value(values))
        out = tape.call(NUMPY.stack, [values], {}, result)
        if type(values) in (tuple, list) and result.ndim == 2 and result.dtype == _FLOAT64:
            if all((isinstance(v, _Arr) and v.shape == result.shape[:1]) or type(v) is float for v in values):
                tape.stacks[out.name] = [tape.operand(v) for v in values]  # written out as column assignments
        return out

    def take(table: Any, index: Any) -> Any:  # NUMPY's: the table's entries along its last axis
        if not isinstance(table, np.ndarray):
            return tape.call(NUMPY.take, [table, index], {}, NUMPY.take(_value(table), _value(index)))
        return tape.call(f"{tape.constant(table)}.take", [index], {"axis": -1}, NUMPY.take(table, _value(index)))

    own = {n: getattr(NUMPY, n) for n in vars(NUMPY) if not n.startswith("_")}
    own["max3"] = lambda a, b, c: np.maximum(np.maximum(a, b), c)  # NUMPY's, traced through (two ufuncs)
    return Namespace(**{**own, "stack": stack, "take": take, "columns": kept(NUMPY.columns)}, lookup=lookup, kept=kept)


def _leaves(tape: _Tape, like: Any, names: list[str], borrowed: bool = False) -> Any:
    """Traced inputs shaped like ``like`` (arrays or nested tuples of them), named ``a0``, ``a1``, ... in order."""
    if isinstance(like, tuple):
        values = tuple(_leaves(tape, item, names, borrowed) for item in like)
        return new_named(type(like), values) if hasattr(like, "_fields") else values
    name = f"a{len(names)}"
    names.append(name)
    return _Arr(tape, name, like, viewed=True, borrowed=borrowed)


def _written(tape: _Tape, value: Any) -> str:
    """A returned value as an expression of the generated code; an array the trace made from no input, a copy."""
    if type(value) is dict:
        return "{" + "".join(f"{key!r}: {_written(tape, v)}, " for key, v in value.items()) + "}"
    if isinstance(value, tuple):
        inner = "(" + "".join(_written(tape, v) + ", " for v in value) + ")"
        return inner if type(value) is tuple else f"{tape.constant(new_named)}({tape.constant(type(value))}, {inner})"
    if isinstance(value, np.ndarray):  # made fresh at every call by the function (np.zeros of a shape)
        return f"{tape.constant(value)}.copy()"
    if isinstance(value, _Arr) and value.borrowed:  # the caller's array (or a view of it): a copy of its own
        return f"{value.name}.copy()"
    return tape.operand(value)


def compile_batched(
    function: Callable[..., Any],
    like: Sequence[Any],
    *,
    name: str,
    own: Sequence[int] = (),
    borrowed: Sequence[int] = (),
) -> Callable[..., Any]:
    """``function`` traced on arrays like ``like``, compiled into one straight-line function.

    Args:
        function: the stage, ``function(xp, *inputs)``; every number it reads that is not an
            input is a constant of the compiled function.
        like: example inputs: arrays and (named) tuples of arrays, or None for an argument
            the compiled function takes and ignores; the compiled function takes inputs of the
            same shapes and dtypes (the trace runs on these, so give typical values).
        name: the compiled function's name (in tracebacks).
        own: positions in the returned tuple whose arrays the compiled function keeps in
            buffers of its own, written again at its next call (the caller's state until
            then); every other array it returns is new at every call.
        borrowed: positions of inputs that may be such buffers: an array of theirs (or a
            view of one) that the function returns is returned as a copy.

    Raises:
        Untraceable: the stage needs the values of its inputs (a test, a number, a write
            into an array it did not make).
    """
    tape = _Tape()
    names: list[str] = []
    inputs = [
        None
        if item is None
        else _leaves(tape, item, names, k in borrowed)
        if isinstance(item, tuple)
        else _Arr(tape, f"i{k}", item, True, k in borrowed)
        for k, item in enumerate(like)
    ]
    try:
        with np.errstate(all="ignore"):  # the example's own warnings are not the stage's
            result = function(_namespace(tape), *inputs)
    except Untraceable as error:
        raise Untraceable(f"{name}: {error}") from None
    except Exception as error:  # NumPy or the code met a traced array where it needs a number
        raise Untraceable(f"{name}: {type(error).__name__}: {error}") from None
    kept = set(_VALUE.findall(" ".join(_written(tape, result[k]) for k in own)))
    body = ["    " + line for line in _buffered(tape, f"return {_written(tape, result)}", kept)]
    used = set(_NAME.findall("\n".join(body)))
    lines = [f"def {name}({', '.join(f'i{k}' for k in range(len(like)))}):"]
    leaves = itertools.count()
    for k, item in enumerate(like):
        if isinstance(item, tuple):
            lines += _unpacking(f"i{k}", item, used, leaves)
    source = "\n".join([*lines, *body]) + "\n"
    namespace: dict[str, Any] = dict(tape.constants)
    exec(compile(source, f"<omr_gym.batched_kernel {name}>", "exec"), namespace)
    compiled = namespace[name]
    compiled.__source__ = source  # for a reader: print(envs.unwrapped._batched_step.__source__)
    return compiled


_NAME = re.compile(r"\ba\d+\b")
_VALUE = re.compile(r"\bv\d+\b")

#: The ufuncs whose ``out`` NumPy wants by name (a third positional argument is deprecated for them).
_OUT_BY_NAME = frozenset({np.maximum, np.minimum, np.fmax, np.fmin})


def _buffered(tape: _Tape, returned: str, kept: set[str]) -> list[str]:
    """The recorded lines and ``returned``, each array the stage only uses inside made in a buffer of its own.

    A ufunc's result that is not returned and shares no memory with another array is written
    into one of the compiled function's buffers (``out=``), free again after its last use:
    no allocation at every call, and a few buffers that stay in the cache.  What the stage
    returns is a new array at every call, as the function's own, but the arrays named in
    ``kept`` (the outputs it keeps, ``compile_batched``'s ``own``), which a ufunc made and
    nothing else returned shares: each in a buffer of its own that no other value uses.
    """
    uses = [_VALUE.findall(line.split(" = ", 1)[1]) for line in tape.lines]
    last: dict[str, int] = {}
    for i, names in enumerate([*uses, _VALUE.findall(returned)]):
        for n in names:
            last[n] = i
    out_names = set(_VALUE.findall(returned))
    counts: dict[str, int] = {}
    for n in _VALUE.findall(returned):
        counts[n] = counts.get(n, 0) + 1
    kept = {n for n in kept if counts.get(n) == 1}  # returned once, inside the kept outputs only
    free: dict[tuple[str, tuple[int, ...]], list[str]] = {}
    held: dict[str, tuple[tuple[str, tuple[int, ...]], str]] = {}  # name -> (kind, buffer)
    lines = []
    for i, line in enumerate(tape.lines):
        name = line.split(" = ", 1)[0]
        array, made, columns = tape.arrays[name], tape.ufuncs.get(name), tape.stacks.get(name)
        buffer = None
        if made is not None and name in kept and not array.viewed:  # kept until the next call: never freed
            buffer = tape.constant(np.empty(array.value.shape, array.value.dtype))
        elif (made or columns) and name in last and name not in out_names and not array.viewed:
            value = array.value
            kind = (value.dtype.str, value.shape)
            pool = free.setdefault(kind, [])
            buffer = pool.pop() if pool else tape.constant(np.empty(value.shape, value.dtype))
            held[name] = (kind, buffer)
        if made is not None and buffer is not None:
            ufunc, operands = made
            out = buffer if tape.constants[ufunc] not in _OUT_BY_NAME else f"out={buffer}"  # by position: quicker
            line = f"{name} = {ufunc}({', '.join(operands)}, {out})"
        if columns is not None:  # the stack's own loop, written out: a new array, or a buffer
            shape = array.value.shape
            target = buffer or f"{tape.constant(np.empty)}({tape.operand(shape)}, {tape.constant(_FLOAT64)})"
            lines.append(f"{name} = {target}")
            line = "; ".join(f"{name}[:, {j}] = {column}" for j, column in enumerate(columns))
        lines.append(line)
        for n in uses[i]:  # a buffer is free after the line that uses its array last
            if last[n] == i and n in held:
                kind, buffer = held.pop(n)
                free[kind].append(buffer)
    return [*lines, returned]


def batched_law(
    config: EnvConfig, path: Path, low: np.ndarray, high: np.ndarray, state: State
) -> Callable[[State], Any]:
    """What every robot of a batched env on ``path`` computes at its state, compiled for arrays like ``state``'s.

    ``law(state)`` gives the law (:func:`~omr_gym.dynamics.evaluate_law`), the largest feasible
    u_R, the observation (``low`` and ``high`` its bounds) and the episode end
    (:func:`~omr_gym.closed_loop.episode_end`): ``(ev, u_feasible, obs, off_path, path_end)``,
    on the paper's robot (whose measured state is the true one).  ``ev``'s arrays are the
    compiled law's own, written again at its next call (the env's state until its next
    step); the others are new at every call.  ``state`` is a typical
    input (the trace runs on it).  The t(s) look-up stays a call where it does not trace.

    Raises:
        Untraceable: the path is not one of :mod:`omr_gym.paths`' own, or its frame does not trace.
    """
    law = functools.partial(_law, config, low, high)
    try:
        return compile_batched(lambda xp, s: law(traced_path(path, xp), s, xp), [state], name="law", own=(0,))
    except Untraceable:
        return compile_batched(lambda xp, s: law(traced_path(path, xp, True), s, xp), [state], name="law", own=(0,))


def batched_step(
    config: EnvConfig, saturation: SaturationFn | None, state: State, u_R: np.ndarray, ev: LawEvaluation
) -> Callable[[State, np.ndarray, LawEvaluation], Any]:
    """A step of the paper's robots from ``state`` with u_R where the law is ``ev``, compiled for arrays like these.

    ``step(state, u_R, ev)`` gives ``(cost, moved, step_keys, reward)``: :func:`~omr_gym.cost.stage_cost`,
    :func:`~omr_gym.dynamics.advance` with ``saturation`` (traced through, or a call in the compiled code) and
    :func:`~omr_gym.info.step_info`.  It does not depend on the path.  ``ev`` may be a
    compiled law's own arrays: none of them is returned but as a copy.
    """
    drive = ideal_drive(config.robot)

    def step(xp: Namespace, s: State, u: Any, e: LawEvaluation, kept: bool) -> tuple[Any, ...]:
        cost = stage_cost(config, e, u, xp, None)
        strategy = xp.kept(saturation) if kept and saturation is not None else saturation
        moved = advance(s, u, e.law, config, strategy, drive, xp)
        return cost, moved, step_info(u, e, moved, cost, xp), -cost.total

    try:  # the strategy traced through (clip and scale are NumPy operations), else kept a call
        return compile_batched(functools.partial(step, kept=False), [state, u_R, ev], name="step", borrowed=(2,))
    except Untraceable:
        return compile_batched(functools.partial(step, kept=True), [state, u_R, ev], name="step", borrowed=(2,))


def _law(
    config: EnvConfig, low: np.ndarray, high: np.ndarray, path: Any, state: State, xp: Namespace
) -> tuple[Any, ...]:
    """The law at ``state``, the largest feasible u_R, the observation and the episode end (the paper's robot)."""
    ev = evaluate_law(state, path, config, xp)
    u_feasible = max_feasible_speed(ev.law, config.robot.q_max, xp)
    obs = observe(config, path, ev, state.theta, state.s, u_feasible, low, high, xp, None)
    return (ev, u_feasible, obs, *episode_end(config, path, ev, state.s, xp))
