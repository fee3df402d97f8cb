"""The batched env's compiled stages (omr_gym.batched_kernel) compute what its own functions compute, bit for bit.

The batched env is stepped beside a copy of itself that runs its functions uncompiled, in
every configuration the compiled code serves, through resets, time limits and states off
the path; everything both return must be equal to the bit and of the same types.  The
tracer's own rules are checked on small functions: what needs a value is refused, what it
writes is recorded, and no array it returns is one of its buffers or changes later.
"""

from __future__ import annotations

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest
from conftest import STAGE_CONFIGS

from omr_gym import ENV_ID
from omr_gym.backend import NUMPY
from omr_gym.batched_kernel import batched_law, compile_batched
from omr_gym.dynamics import State
from omr_gym.kernel import Untraceable
from omr_gym.paths import Circle, FunctionOrientation

N = 16

#: Configurations whose step and law are compiled (one path for every sub-env, the paper's robot).
COMPILED = [*STAGE_CONFIGS, {"u_ref": 0.3, "max_distance": 0.25}]

#: Configurations whose step is compiled but not the law: no one path for all, or a path that does not trace.
STEP_ONLY = [
    {"path": "random"},
    {"path": ["eight", "circle"]},
    {"path": [(0.0, 0.0), (1.0, 0.5), (2.0, 0.0), (3.0, 1.0)]},
]


def flat(value, key=""):
    """(key, leaf) pairs of nested dicts, tuples and lists, in order."""
    if isinstance(value, dict):
        return [leaf for k in value for leaf in flat(value[k], f"{key}/{k}")]
    if isinstance(value, tuple | list):
        return [leaf for i, v in enumerate(value) for leaf in flat(v, f"{key}[{i}]")]
    return [(key, value)]


def assert_same(a, b, flags: bool = True) -> None:
    """Equal to the bit and of the same types; object arrays (paths, final observations) element by element.

    ``flags``: whether arrays must agree in writeability too (a deep copy makes every array writeable).
    """
    left, right = flat(a), flat(b)
    assert [k for k, _ in left] == [k for k, _ in right]
    for (key, x), (_, y) in zip(left, right, strict=True):
        assert type(x) is type(y), key
        if isinstance(x, np.ndarray):
            assert (x.dtype, x.shape) == (y.dtype, y.shape), key
            assert not flags or x.flags.writeable == y.flags.writeable, key
            if x.dtype == object:
                for p, q in zip(x, y, strict=True):
                    assert type(p) is type(q), key
                    if isinstance(p, np.ndarray):
                        assert p.tobytes() == q.tobytes(), key
            else:
                assert x.tobytes() == y.tobytes(), key
        else:
            assert x == y or (x != x and y != y), key


def pair(mode: str, **config):
    """The batched env and a copy of it that runs its functions uncompiled."""
    envs = [
        gym.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point", autoreset_mode=mode, **config)
        for _ in range(2)
    ]
    plain = envs[1].unwrapped
    plain._batched_step, plain._compiles_laws = None, False
    return envs


def actions(steps: int, seed: int = 1) -> np.ndarray:
    """Speeds below, inside and above the action box (the clip), and often over the wheel limit."""
    return np.random.default_rng(seed).uniform(-0.1, 0.8, size=(steps, N, 1))


def compiled_law(env) -> bool:
    return any(law is not None for _, law in env.unwrapped._batched_laws.values())


@pytest.mark.parametrize("mode", ["next-step", "same-step"])
@pytest.mark.parametrize("config", COMPILED + STEP_ONLY, ids=repr)
def test_the_compiled_env_is_the_uncompiled_one_bit_for_bit(config, mode):
    compiled, plain = pair(mode, max_episode_steps=60, **config)
    assert_same(compiled.reset(seed=3), plain.reset(seed=3))
    ended = 0
    for a in actions(250):
        out = compiled.step(a)
        assert_same(out, plain.step(a))
        ended += int(np.count_nonzero(out[2] | out[3]))
    assert ended > N  # episodes ended and started again (time limit, off the path)
    assert compiled.unwrapped._batched_step is not None
    assert compiled_law(compiled) is (config in COMPILED)


def test_a_partial_reset_and_a_reset_with_options_are_the_uncompiled_ones():
    compiled, plain = pair("disabled", max_episode_steps=40)
    every_third = np.arange(N) % 3 == 0
    for env in (compiled, plain):
        env.reset(seed=0)
    ended = np.zeros(N, dtype=bool)
    for k, a in enumerate(actions(120, seed=2)):
        if (
            ended.any() or k % 25 == 24
        ):  # the ended sub-envs, and every 25 steps a third of them from a start of its own
            options = {"reset_mask": ended | (k % 25 == 24) * every_third}
            if k % 25 == 24:
                options["errors"] = (0.05, -0.02, 0.1)
            assert_same(compiled.reset(options=options), plain.reset(options=options))
        out = compiled.step(a)
        assert_same(out, plain.step(a))
        ended = out[2] | out[3]


def test_the_perturbed_robot_and_a_users_orientation_are_not_compiled():
    perturbed = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", perturbation="realistic")
    perturbed.reset(seed=0)
    assert perturbed.unwrapped._batched_step is None and not compiled_law(perturbed)
    path = Circle(1.0, orientation=FunctionOrientation(lambda s: 0.1 * np.sin(s), lambda s: 0.1 * np.cos(s)))
    users = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", path=path)
    users.reset(seed=0)
    assert users.unwrapped._batched_step is not None and not compiled_law(users)


def test_nothing_returned_changes_at_a_later_step():
    """The compiled code writes its temporaries into buffers: none of them is ever handed out."""
    env = gym.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point", autoreset_mode="same-step")
    kept = [env.reset(seed=0)]
    copies = [copy.deepcopy(kept[0])]
    for a in actions(40):
        out = env.step(a)
        kept.append(out)
        copies.append(copy.deepcopy(out))
    for out, snapshot in zip(kept, copies, strict=True):
        assert_same(out, snapshot, flags=False)
    law = env.unwrapped._batched_laws[id(env.unwrapped.paths[0])][1]
    buffers = [v for k, v in law.__globals__.items() if k.startswith("_k") and isinstance(v, np.ndarray)]
    assert any(b.shape == (N,) for b in buffers)  # the law has buffers of its own ...
    last = [leaf for _, leaf in flat(kept[-1]) if isinstance(leaf, np.ndarray) and leaf.dtype != object]
    assert not any(np.shares_memory(leaf, b) for leaf in last for b in buffers if b.shape == (N,))  # ... not given


def test_pickled_and_copied_envs_compile_again_and_step_alike():
    env = gym.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point").unwrapped
    env.reset(seed=0)
    for a in actions(20):
        env.step(a)
    for other in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        plain = copy.deepcopy(env)
        plain._batched_step, plain._compiles_laws = None, False
        assert other._batched_step is not None and other._batched_step is not env._batched_step
        for a in actions(30, seed=4):
            assert_same(other.step(a), plain.step(a))
        assert compiled_law(other)


# ---------------------------------------------------------------------------------- tracer


def values(seed: int = 0, n: int = 8) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=n)


def test_a_compiled_function_computes_its_function_on_new_values():
    def f(xp, a, b):
        c = xp.sin(a) * 2.0 + b / 3.0
        d = xp.maximum(c, -a)
        return {"c": c, "pair": (d * d, xp.where(d > 0.5, d, 0.0))}

    compiled = compile_batched(f, [values(0), values(1)], name="f")
    for seed in range(3):
        a, b = values(10 + seed), values(20 + seed)
        assert_same(compiled(a, b), f(NUMPY, a, b))


def test_a_float_operand_keeps_a_float32_array_float32():
    compiled = compile_batched(lambda xp, a: a * 0.1 + 1.0, [values().astype(np.float32)], name="f")
    a = values(3).astype(np.float32)
    out = compiled(a)
    assert out.dtype == np.float32
    assert out.tobytes() == (a * 0.1 + 1.0).tobytes()


def test_an_array_written_in_place_is_recorded():
    def f(xp, a):
        b = a * 2.0
        np.maximum(b, 0.5, out=b)
        return np.minimum(b, 1.5, out=b)

    compiled = compile_batched(f, [values()], name="f")
    a = values(5)
    assert_same(compiled(a), f(NUMPY, a))


def test_a_view_of_an_array_written_in_place_keeps_it_out_of_the_buffers():
    def f(xp, a):
        b = a * 2.0
        np.maximum(b, 0.5, out=b)
        head = b[:3]  # a view of what the second name holds, returned
        return head, (a + 1.0) * 3.0  # later temporaries must not be written where head lives

    compiled = compile_batched(f, [values()], name="f")
    first = compiled(values(5))
    snapshot = first[0].copy()
    assert_same(compiled(values(6)), f(NUMPY, values(6)))
    assert first[0].tobytes() == snapshot.tobytes()


@pytest.mark.parametrize(
    "function",
    [
        lambda xp, a: a if a[0] > 0.0 else -a,  # a test on a value
        lambda xp, a: float(a[0]) * a,  # a number
        lambda xp, a: np.maximum(a, 0.0, out=a),  # writing into an input
        lambda xp, a: (b := a * 2.0, b[:2], np.maximum(b, 0.0, out=b))[2],  # into an array a view shares
        lambda xp, a: np.count_nonzero(a > 0.0) * a,  # a reduction to a number
        lambda xp, a: a.tolist(),  # a method the tracer does not know
    ],
    ids=["test", "number", "input", "view", "reduction", "method"],
)
def test_what_needs_a_value_is_refused(function):
    with pytest.raises(Untraceable):
        compile_batched(function, [values()], name="f")


def test_a_returned_array_is_new_at_every_call():
    def f(xp, a):
        zeros = np.zeros(np.shape(a))  # made from no input: returned as a copy
        t = a * 3.0
        kept = getattr(xp, "kept", lambda function: function)  # (the compiler's namespace keeps the call)
        # A kept call may return its argument, on values other than the traced ones.
        return zeros, t + 1.0, kept(lambda x: x if x[0] > 100.0 else x.copy())(t * 2.0)

    compiled = compile_batched(f, [values()], name="f")
    a = values(1) + 100.0
    first = compiled(a)
    snapshot = copy.deepcopy(first)
    for array in first:
        array[:] = 7.0
    second = compiled(a)
    assert_same(second, f(NUMPY, a))
    assert_same(compiled(values(2)), f(NUMPY, values(2)))
    assert_same(compiled(a), f(NUMPY, a))
    assert not any(np.shares_memory(x, y) for x in first for y in second)
    assert_same(snapshot, f(NUMPY, a))


def test_many_temporaries_share_few_buffers_and_stay_right():
    def f(xp, a):
        total = a
        for k in range(12):  # 36 operations whose results live one or two lines
            total = (total * 0.5 + a * float(k)) / 1.5
        return total

    compiled = compile_batched(f, [values()], name="f")
    buffers = [k for k, v in compiled.__globals__.items() if isinstance(v, np.ndarray) and v.shape == (8,)]
    assert 0 < len(buffers) <= 3
    for seed in range(3):
        a = values(seed)
        assert_same(compiled(a), f(NUMPY, a))


def test_kept_outputs_are_the_functions_own_and_a_borrowing_function_returns_copies():
    def law(xp, a):
        shared = a - 1.0  # kept and returned beside: new at every call
        return (a * 2.0 + 1.0, xp.sin(a), shared), shared

    compiled = compile_batched(law, [values()], name="law", own=(0,))
    first = compiled(values(1))
    kept = [x.copy() for x in first[0]]
    second = compiled(values(2))
    assert all(x is y for x, y in zip(first[0][:2], second[0][:2], strict=True))  # written again in place
    assert_same(second, law(NUMPY, values(2)))
    assert first[1] is not second[1] and first[1].tobytes() == (values(1) - 1.0).tobytes()
    assert first[0][2] is first[1]
    assert any(x.tobytes() != y.tobytes() for x, y in zip(kept, second[0], strict=True))

    def step(xp, pair, b):
        return pair[0], pair[1][1:], pair[0] * b  # an input and a view of one, returned

    borrowing = compile_batched(step, [second[0], values()], name="step", borrowed=(0,))
    out = borrowing(second[0], values(3))
    assert_same(out, step(NUMPY, second[0], values(3)))
    assert not any(np.shares_memory(x, y) for x in out[:2] for y in second[0])


def test_a_users_path_is_not_traced():
    class Mine(Circle):
        pass

    zeros = np.zeros(4)
    with pytest.raises(Untraceable):
        batched_law(gym.make(ENV_ID).unwrapped.config, Mine(1.0), zeros[:3], zeros[:3], State(*[zeros] * 4))
