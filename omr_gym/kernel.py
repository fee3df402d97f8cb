"""The single env's formulas compiled for its configuration: traced once, run as straight-line code.

The maths is written once against a :class:`~omr_gym.backend.Namespace` and runs on floats,
NumPy arrays and CasADi symbols alike (:mod:`omr_gym.backend`).  On floats that costs the
single env most of its step: evaluating the law at a state is some fifteen Python calls
(the frame, its t(s), the curve, the orientation, the errors, Eq. 9, Eq. 4), each with its
arguments, named results and namespace look-ups, for about a hundred float operations
(before this module, the env's step ran at 0.6x Pendulum-v1's and the same step written
out by hand in one function at 1.6x: ``benchmarks/flat_step.py``, docs/benchmarks.md).

:func:`compile_stage` runs one of those functions once on *symbolic floats*: a recording
namespace and recording numbers that write down every operation the function makes, in
the order it makes it, with the configuration's numbers (gains, robot, weights, the path's
sizes) folded in as the constants they are.  What it wrote down becomes one Python function
of the stage's inputs: the same IEEE operations on the same values, so the same floats,
bit for bit (``tests/test_kernel.py`` compares every stage with the function it came from,
and ``tests/step_trace.py`` the whole env).  A test on a value (the wheel limit, the
constraint cost) is traced on both of its sides and stays a branch; the saturation
strategy stays a call (it runs NumPy), and so does a path's t(s) where it does not trace.
Code that needs a value to run raises :class:`Untraceable`, and only the project's own
paths and orientations are traced (a user's function may read state that a trace would
freeze): such a stage is its own function, bound to the same arguments, and nothing else
changes.

Each env compiles its stages at construction and again when its path changes (a reset on
``"random"`` or a path choice draws a new one); ``OMRPathFollowEnv`` drops them when
pickled or copied and compiles them again after (code does not pickle).  Compiling one
env's stages takes about 10 ms.
"""

from __future__ import annotations

import functools
import itertools
import math
import re
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NamedTuple

import numpy as np

from omr_gym.backend import MATH, Namespace, new_named
from omr_gym.closed_loop import episode_end
from omr_gym.config import EnvConfig, Observation
from omr_gym.control_law import LawOutput, max_feasible_speed
from omr_gym.cost import StageCost, stage_cost
from omr_gym.dynamics import Advance, Drive, LawEvaluation, SaturationFn, State, advance, evaluate_law, ideal_drive
from omr_gym.info import EpisodeEnd, nominal_step_info
from omr_gym.observation import observe
from omr_gym.paths import FunctionOrientation, Path

__all__ = ["Stages", "Untraceable", "compile_stage", "constant_name", "env_stages", "traced_path"]


_FLOAT64, _FLOAT32 = np.dtype(float), np.dtype(np.float32)


class Untraceable(Exception):
    """The function asked a symbolic float for something only a number has (its value, an index)."""


class _Branch(Exception):
    """A test on a symbolic value whose side has not been chosen yet (the tracer explores both)."""

    def __init__(self, condition: str) -> None:
        super().__init__(condition)
        self.condition = condition


class _Tape:
    """The operations of one run of a traced function, and the decisions taken at its tests so far."""

    def __init__(self, decisions: Sequence[bool], constants: dict[str, Any]) -> None:
        self.lines: list[str] = []
        self.decisions = list(decisions)
        self.taken = 0
        self.count = 0
        self.constants = constants  # global name -> object, shared by every run of one compilation

    def new(self, expression: str) -> _Sym:
        name = f"v{self.count}"
        self.count += 1
        self.lines.append(f"{name} = {expression}")
        return _Sym(self, name)

    def operand(self, value: Any) -> str:
        """``value`` as it is written in the generated code."""
        if isinstance(value, _Sym):
            if value.tape is not self:
                raise Untraceable("a symbolic value of another trace")
            return value.name
        if type(value) is float and math.isfinite(value):
            return f"({value!r})"  # repr round-trips a float exactly; parentheses for the sign
        if type(value) in (int, bool) or value is None:
            return f"({value!r})"
        return self.constant(value)

    def constant(self, value: Any) -> str:
        return constant_name(self.constants, value)

    def decide(self, condition: _Sym) -> bool:
        if self.taken < len(self.decisions):
            choice = self.decisions[self.taken]
            self.taken += 1
            self.lines.append(f"#if {condition.name} {choice}")
            return choice
        raise _Branch(condition.name)


def constant_name(constants: dict[str, Any], value: Any) -> str:
    """The generated code's global name of ``value`` (the same object, the same name), added to ``constants``."""
    for name, known in constants.items():
        if known is value:
            return name
    name = f"_k{len(constants)}"
    constants[name] = value
    return name


def _binary(symbol: str, reflected: bool = False) -> Callable[[_Sym, Any], _Sym]:
    def operation(self: _Sym, other: Any) -> _Sym:
        tape = self.tape
        left, right = (other, self) if reflected else (self, other)
        return tape.new(f"{tape.operand(left)} {symbol} {tape.operand(right)}")

    return operation


class _Sym:
    """A float of the traced function, known by the name of the generated code's variable."""

    __slots__ = ("name", "tape")
    __hash__ = None  # type: ignore[assignment]  # == records a comparison
    __array_ufunc__ = None  # a NumPy number meeting a symbol defers to its reflected operation

    def __init__(self, tape: _Tape, name: str) -> None:
        self.tape, self.name = tape, name

    __add__, __radd__ = _binary("+"), _binary("+", True)
    __sub__, __rsub__ = _binary("-"), _binary("-", True)
    __mul__, __rmul__ = _binary("*"), _binary("*", True)
    __truediv__, __rtruediv__ = _binary("/"), _binary("/", True)
    __pow__, __rpow__ = _binary("**"), _binary("**", True)
    __lt__, __le__, __gt__, __ge__ = _binary("<"), _binary("<="), _binary(">"), _binary(">=")
    __eq__, __ne__ = _binary("=="), _binary("!=")  # type: ignore[assignment]

    def __neg__(self) -> _Sym:
        return self.tape.new(f"-{self.name}")

    def __abs__(self) -> _Sym:
        return self.tape.new(f"abs({self.name})")

    def __getitem__(self, index: Any) -> _Sym:
        return self.tape.new(f"{self.name}[{self.tape.operand(index)}]")

    def __bool__(self) -> bool:
        return self.tape.decide(self)

    def _refuse(self, *args: Any) -> Any:
        raise Untraceable(f"the traced code needs the value of {self.name}")

    __float__ = __int__ = __index__ = __iter__ = __array__ = _refuse


def _namespace(tape: _Tape) -> Namespace:
    """:data:`~omr_gym.backend.MATH`'s operations, recorded (its name is ``"math"``: the float branches run)."""

    def call(name: str) -> Callable[..., Any]:
        function = getattr(MATH, name)

        def record(*args: Any) -> Any:
            if not any(isinstance(a, _Sym) for a in args):
                return function(*args)  # constants fold, as the float code computes them
            return tape.new(f"{tape.constant(function)}({', '.join(tape.operand(a) for a in args)})")

        return record

    def where(condition: Any, a: Any, b: Any) -> Any:
        if not isinstance(condition, _Sym):
            return a if condition else b
        return tape.new(f"({tape.operand(a)} if {condition.name} else {tape.operand(b)})")

    def maximum(a: Any, b: Any) -> Any:  # MATH's: b if b > a else a
        if not (isinstance(a, _Sym) or isinstance(b, _Sym)):
            return MATH.maximum(a, b)
        x, y = tape.operand(a), tape.operand(b)
        return tape.new(f"({y} if {y} > {x} else {x})")

    def minimum(a: Any, b: Any) -> Any:  # MATH's: b if b < a else a
        if not (isinstance(a, _Sym) or isinstance(b, _Sym)):
            return MATH.minimum(a, b)
        x, y = tape.operand(a), tape.operand(b)
        return tape.new(f"({y} if {y} < {x} else {x})")

    def logical_not(a: Any) -> Any:
        return tape.new(f"(not {a.name})") if isinstance(a, _Sym) else MATH.logical_not(a)

    def float32(values: Any) -> Any:  # MATH's: np.array(values, float32), called without its Python wrapper
        array, dtype = tape.constant(np.array), tape.constant(_FLOAT32)
        return tape.new(f"{array}(({', '.join(tape.operand(v) for v in values)},), {dtype})")

    def stack(values: Any) -> Any:  # MATH's: np.array(values, float64), called without its Python wrapper
        array, dtype = tape.constant(np.array), tape.constant(_FLOAT64)
        return tape.new(f"{array}(({', '.join(tape.operand(v) for v in values)},), {dtype})")

    def lookup(function: Callable[[Any, Namespace], Any], s: Any) -> Any:  # a call kept: function(s, MATH)
        return tape.new(f"{tape.constant(function)}({tape.operand(s)}, {tape.constant(MATH)})")

    def kept(function: Callable[..., Any]) -> Callable[..., Any]:  # a function the code calls, kept a call
        def record(*args: Any) -> Any:
            return tape.new(f"{tape.constant(function)}({', '.join(tape.operand(a) for a in args)})")

        return record

    def take(values: Any, index: Any) -> Any:  # values[index], the list a constant
        return tape.new(f"{tape.constant(values)}[{tape.operand(index)}]")

    names = ("sin", "cos", "arcsin", "arctan2", "sqrt", "abs", "floor", "ceil", "max3", "hypot", "index")
    return Namespace(
        name="math",
        **{n: call(n) for n in names},
        where=where,
        maximum=maximum,
        minimum=minimum,
        logical_not=logical_not,
        stack=stack,
        lookup=lookup,
        kept=kept,
        take=take,
        float32=float32,
    )


def _symbols(tape: _Tape, like: Any, names: list[str]) -> Any:
    """Symbolic inputs shaped like ``like`` (a float or nested tuples), named ``a0``, ``a1``, ... in order."""
    if isinstance(like, tuple):
        values = tuple(_symbols(tape, item, names) for item in like)
        return new_named(type(like), values) if hasattr(like, "_fields") else values
    name = f"a{len(names)}"
    names.append(name)
    return _Sym(tape, name)


def _written(tape: _Tape, value: Any) -> str:
    """A returned value as an expression of the generated code (named tuples and dicts rebuilt as they were)."""
    if type(value) is dict:
        return "{" + "".join(f"{key!r}: {_written(tape, v)}, " for key, v in value.items()) + "}"
    if isinstance(value, tuple):
        inner = "(" + "".join(_written(tape, v) + ", " for v in value) + ")"
        if type(value) is tuple:
            return inner
        return f"{tape.constant(new_named)}({tape.constant(type(value))}, {inner})"
    return tape.operand(value)


def compile_stage(function: Callable[..., Any], like: Sequence[Any], *, name: str) -> Callable[..., Any]:
    """``function`` traced on symbolic inputs shaped like ``like``, compiled into one function.

    Args:
        function: the stage, ``function(xp, *inputs)``: every number it reads that is not an
            input (gains, sizes, weights) is a constant of the compiled function.
        like: example inputs: floats and (named) tuples of floats, or None for an argument the
            compiled function takes and ignores (the stage passes None on); the compiled
            function takes inputs of the same shapes.
        name: the compiled function's name (in tracebacks).

    Raises:
        Untraceable: the stage needs a value of its inputs to run (an index, a NumPy call),
            or has more than :data:`MAX_TESTS` nested tests on them.
    """
    constants: dict[str, Any] = {}

    def inputs(tape: _Tape) -> list[Any]:
        """The symbolic inputs: a tuple's floats by name (:func:`_unpacking`), a float the argument itself."""
        names: list[str] = []
        return [
            None if item is None else _symbols(tape, item, names) if isinstance(item, tuple) else _Sym(tape, f"i{k}")
            for k, item in enumerate(like)
        ]

    def run(decisions: list[bool]) -> tuple[_Tape, Any, _Branch | None]:
        tape = _Tape(decisions, constants)
        symbols = inputs(tape)
        try:
            return tape, function(_namespace(tape), *symbols), None
        except _Branch as branch:
            return tape, None, branch
        except Untraceable:
            raise
        except Exception as error:  # NumPy or the code met a symbol where it needs a number
            raise Untraceable(f"{name}: {type(error).__name__}: {error}") from None

    def block(decisions: list[bool], indent: str) -> list[str]:
        if len(decisions) > MAX_TESTS:
            raise Untraceable(f"{name}: more than {MAX_TESTS} nested tests")
        tape, result, branch = run(decisions)
        start = 0
        if decisions:  # the enclosing blocks wrote the lines up to the last decision
            start = [i for i, line in enumerate(tape.lines) if line.startswith("#")][len(decisions) - 1] + 1
        own = [indent + line for line in tape.lines[start:]]
        if branch is None:
            lines = [*own, f"{indent}return {_written(tape, result)}"]
        else:
            lines = [
                *own,
                f"{indent}if {branch.condition}:",
                *block([*decisions, True], indent + "    "),
                f"{indent}else:",
                *block([*decisions, False], indent + "    "),
            ]
        if not decisions:
            return lines
        # The runs number their values alike: a block's own values get the block's suffix, so
        # that every name of the compiled function is defined once.
        suffix = "_" + "".join("1" if d else "0" for d in decisions)
        own_names = {m[2] for m in map(_DEFINITION.match, tape.lines[start:]) if m}
        if not own_names:
            return lines
        rename = re.compile(r"\b(" + "|".join(sorted(own_names)) + r")\b")
        return [rename.sub(lambda m: m[1] + suffix, line) for line in lines]

    body = _inlined(block([], "    "))
    used = set(_NAME.findall("\n".join(body)))
    lines = [f"def {name}({', '.join(f'i{k}' for k in range(len(like)))}):"]
    leaves = 0
    for k, item in enumerate(like):
        if isinstance(item, tuple):
            lines += _unpacking(f"i{k}", item, used, itertools.count(leaves))
            leaves += _size(item)
    source = "\n".join([*lines, *body]) + "\n"
    namespace: dict[str, Any] = dict(constants)
    exec(compile(source, f"<omr_gym.kernel {name}>", "exec"), namespace)
    compiled = namespace[name]
    compiled.__source__ = source  # for a reader: print(env.unwrapped._stages.law.__source__)
    return compiled


#: Nested tests on symbolic values a stage may make (the env's make at most three).
MAX_TESTS = 8

_NAME = re.compile(r"\b(?:a\d+|v\d+(?:_[01]+)?)\b")
_DEFINITION = re.compile(r"^(\s*)(v\d+(?:_[01]+)?) = (.*)$")
_SPLIT = re.compile(r"\b(a\d+|v\d+(?:_[01]+)?)\b")


def _inlined(lines: list[str]) -> list[str]:
    """The lines with every value used once written into its use: fewer stores and loads, the same operations.

    Every recorded operation is pure (float arithmetic, the namespace's functions, the kept
    calls), so computing one inside the expression that uses it computes the same value.
    A name defined in both sides of a branch is left as it is.  Each line is split once
    into its text and its names; a use is replaced by the defining expression's own parts,
    so the names inside it stay where they were found.
    """
    heads: list[str | None] = []
    bodies: list[list[Any]] = []
    definitions: dict[str, list[int]] = {}
    uses: dict[str, int] = {}
    where: dict[str, tuple[list[Any], int]] = {}  # a name's (last) use: the parts that hold it
    for i, line in enumerate(lines):
        match = _DEFINITION.match(line)
        head, body = (f"{match[1]}{match[2]} = ", match[3]) if match else ("", line)
        if match:
            definitions.setdefault(match[2], []).append(i)
        parts: list[Any] = _SPLIT.split(body)  # text, name, text, name, ..., text
        for k in range(1, len(parts), 2):
            uses[parts[k]] = uses.get(parts[k], 0) + 1
            where[parts[k]] = (parts, k)
        heads.append(head)
        bodies.append(parts)
    once = [at[0] for name, at in definitions.items() if len(at) == 1 and uses.get(name) == 1]
    for at in sorted(once, reverse=True):  # the last first: its use already holds the later ones
        name = _DEFINITION.match(lines[at])[2]  # type: ignore[index]
        holder, k = where[name]
        holder[k] = ["(", bodies[at], ")"]
        heads[at] = None
    return [head + _joined(body) for head, body in zip(heads, bodies, strict=True) if head is not None]


def _joined(parts: list[Any]) -> str:
    return "".join(_joined(p) if isinstance(p, list) else p for p in parts)


def _size(like: Any) -> int:
    """The floats in an input shaped like ``like``."""
    return sum(_size(item) for item in like) if isinstance(like, tuple) else 1


def _unpacking(argument: str, like: tuple[Any, ...], used: set[str], names: Iterator[int]) -> list[str]:
    """The lines that take an input's used floats out of ``argument``: unpacked whole, or indexed when few are used.

    ``names`` counts the inputs' names on (``a0``, ``a1``, ...) as :func:`_symbols` gave them.
    """
    leaves: list[tuple[str, str]] = []  # (name, index path)

    def walk(item: Any, path: str) -> str:
        if isinstance(item, tuple):
            return "(" + "".join(walk(sub, f"{path}[{j}]") + ", " for j, sub in enumerate(item)) + ")"
        name = f"a{next(names)}"
        leaves.append((name, path))
        return name if name in used else "_"

    target = walk(like, "")
    wanted = [(name, path) for name, path in leaves if name in used]
    if not wanted:
        return []
    unpack_cost = 1 + target.count("(") + len(leaves)  # UNPACK_SEQUENCEs and a store per float
    index_cost = sum(2 + 2 * path.count("[") for _, path in wanted)  # loads, subscripts and a store
    if unpack_cost <= index_cost:
        return [f"    {target} = {argument}"]
    return [f"    {name} = {argument}{path}" for name, path in wanted]


class _TracedPath:
    """A path as :meth:`Path.frame` sees it while being traced; with ``kept``, its t(s) look-up stays a call."""

    frame = Path.frame

    def __init__(self, path: Path, xp: Namespace, kept: bool) -> None:
        self.wrap, self.curve, self.orientation = path.wrap, path.curve, path.orientation
        self.length, self.closed = path.length, path.closed
        parameter = path.parameter

        def look_up(s: Any, _: Namespace) -> Any:
            return xp.lookup(parameter, s)

        self.parameter = look_up if kept else parameter


def traced_path(path: Path, xp: Namespace, kept: bool = False) -> Any:
    """``path`` for tracing with ``xp`` (``kept``: its t(s) a call).

    Only the paths and orientations of :mod:`omr_gym.paths` are traced: a trace runs the
    code once and keeps what it computed, so a user's function that reads changing state
    (a global, a counter) would be frozen; theirs keep their own calls.

    Raises:
        Untraceable: a path class or orientation of the user's (or a ``FunctionOrientation``).
    """
    if type(path).__module__ != Path.__module__ or type(path).frame is not Path.frame:
        raise Untraceable(f"{type(path).__name__} is not one of omr_gym.paths' own paths")
    if isinstance(path.orientation, FunctionOrientation) or type(path.orientation).__module__ != Path.__module__:
        raise Untraceable(f"{type(path.orientation).__name__} runs code of the user's")
    return _TracedPath(path, xp, kept)


class Stages(NamedTuple):
    """The single env's three stages on floats, each compiled where it traces (:func:`env_stages`).

    ``law(state)`` is what the robot computes at its (measured) state: the law there
    (:func:`~omr_gym.dynamics.evaluate_law` on the env's path and config), the largest
    feasible u_R (:func:`~omr_gym.control_law.max_feasible_speed`) and the observation
    (:func:`~omr_gym.observation.observe`; None where it holds the commands in flight, which
    ``observe(ev, theta, s, u_feasible, history)`` then gives);
    ``cost(ev, u_R, q_limit)`` is :func:`~omr_gym.cost.stage_cost` (``q_limit``: None on the
    paper's robot, a perturbed robot's true limit otherwise); ``move(state, u_R, law, drive)``
    is :func:`~omr_gym.dynamics.advance` with the env's saturation strategy;
    ``info(state, ev, u_feasible, step, cost, u_R, k_s, action, off_path, path_end)`` is
    :func:`~omr_gym.info.nominal_step_info` with the robot's q_max and L_w (the paper's
    robot only); ``end(ev, s)`` is :func:`~omr_gym.closed_loop.episode_end` on the env's path;
    ``observe(ev, theta, s, u_feasible, history)`` is :func:`~omr_gym.observation.observe`
    with the env's bounds.
    """

    law: Callable[[State], tuple[LawEvaluation, float, np.ndarray | None]]
    cost: Callable[[LawEvaluation, float, float | None], StageCost]
    move: Callable[[State, float, LawOutput, Drive], Advance]
    info: Callable[..., dict[str, Any]]
    end: Callable[[LawEvaluation, float], EpisodeEnd]
    observe: Callable[[LawEvaluation, float, float, float, Any], np.ndarray]


def env_stages(
    config: EnvConfig,
    path: Path,
    saturation: SaturationFn | None,
    nominal: bool,
    low: list[float],
    high: list[float],
    previous: Stages | None = None,
) -> Stages:
    """The stages of a single env with ``config`` on ``path``: compiled, or the functions themselves.

    The law is compiled for every robot (it runs at the measured pose); the cost and the
    motion only for the paper's robot (``nominal``), whose limit and wheels are constants.
    ``low`` and ``high`` are the observation space's bounds.  ``previous``: the same env's
    stages on another path, whose cost, motion and info (which do not depend on the path)
    are kept.  A stage that does not trace is its own function, bound to the same arguments.
    """
    law: Callable[..., Any] = functools.partial(_law, path, config, low, high)
    cost: Callable[..., Any] = functools.partial(_cost, config)
    move: Callable[..., Any] = functools.partial(_move, config, saturation)
    robot = config.robot
    info: Callable[..., Any] = functools.partial(
        nominal_step_info, q_max=robot.q_max, wheel_distance=robot.wheel_distance
    )
    state = State(0.0, 0.0, 0.0, 0.0)
    ev = evaluate_law(state, path, config, MATH)
    observing: Callable[..., Any] = functools.partial(_observe, config, path, low, high)
    end: Callable[..., Any] = functools.partial(_end, config, path)
    try:
        end = compile_stage(lambda xp, e, s: episode_end(config, path, e, s, xp), [ev, 0.0], name="end")
    except Untraceable:
        pass
    for kept in (False, True):  # the t(s) look-up traced too where it can be, else kept a call
        try:
            law = compile_stage(
                lambda xp, s, k=kept: _law(traced_path(path, xp, k), config, low, high, s, xp), [state], name="law"
            )
            break
        except Untraceable:
            pass
    if previous is not None:
        return Stages(law, previous.cost, previous.move, previous.info, end, observing)
    if nominal:
        drive = ideal_drive(config.robot)
        try:
            cost = compile_stage(lambda xp, e, u, _: stage_cost(config, e, u, xp, None), [ev, 0.0, None], name="cost")
            move = compile_stage(
                lambda xp, s, u, g, _: advance(s, u, g, config, _kept(saturation, xp), drive, xp),
                [state, 0.0, ev.law, None],
                name="move",
            )  # fmt: skip
            step = advance(state, 0.0, ev.law, config, saturation, drive, MATH)
            info = compile_stage(
                lambda xp, s, e, f, m, c, u, k, a, o, p: nominal_step_info(
                    s, e, f, m, c, u, k, a, o, p, robot.q_max, robot.wheel_distance, xp
                ),
                [state, ev, 0.0, step, stage_cost(config, ev, 0.0, MATH), 0.0, 0.0, 0.0, False, False],
                name="info",
            )
        except Untraceable:
            cost = functools.partial(_cost, config)
            move = functools.partial(_move, config, saturation)
            info = functools.partial(nominal_step_info, q_max=robot.q_max, wheel_distance=robot.wheel_distance)
    return Stages(law, cost, move, info, end, observing)


def _kept(saturation: SaturationFn | None, xp: Namespace) -> SaturationFn | None:
    """The strategy as the traced motion calls it: a call in the compiled code (it runs NumPy)."""
    return None if saturation is None else xp.kept(saturation)


def _observe(
    config: EnvConfig,
    path: Path,
    low: list[float],
    high: list[float],
    ev: LawEvaluation,
    theta: float,
    s: float,
    u_feasible: float,
    history: Any,
) -> np.ndarray:
    return observe(config, path, ev, theta, s, u_feasible, low, high, MATH, history)


def _end(config: EnvConfig, path: Path, ev: LawEvaluation, s: float) -> EpisodeEnd:
    return episode_end(config, path, ev, s, MATH)


def _law(
    path: Path, config: EnvConfig, low: list[float], high: list[float], state: State, xp: Namespace = MATH
) -> tuple[LawEvaluation, float, np.ndarray | None]:
    """The law at ``state``, the largest feasible u_R there (m/s) and the observation (None with commands in flight)."""
    ev = evaluate_law(state, path, config, xp)
    u_feasible = max_feasible_speed(ev.law, config.robot.q_max, xp)
    if config.observation is Observation.EXTENDED_HISTORY:
        return ev, u_feasible, None
    return ev, u_feasible, observe(config, path, ev, state.theta, state.s, u_feasible, low, high, xp, None)


def _cost(config: EnvConfig, ev: LawEvaluation, u_R: float, q_limit: float | None) -> StageCost:
    return stage_cost(config, ev, u_R, MATH, q_limit)


def _move(
    config: EnvConfig, saturation: SaturationFn | None, state: State, u_R: float, law: LawOutput, drive: Drive
) -> Advance:
    return advance(state, u_R, law, config, saturation, drive, MATH)
