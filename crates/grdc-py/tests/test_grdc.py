"""Tests of the `grdc` Python package, run by tests/python.rs (which builds the extension
and puts the package on PYTHONPATH). argv[1]: a file for the rollout that python.rs repeats
in Rust and compares bit for bit."""
import json
import os
import sys
import unittest
import warnings

import numpy as np

import grdc

ROLLOUT = sys.argv.pop(1) if len(sys.argv) > 1 else None


def last_available(avail):
    """The highest-numbered available action of every agent: deterministic, and easy to
    repeat on the Rust side."""
    n_actions = avail.shape[-1]
    return (n_actions - 1 - np.argmax(avail[..., ::-1] > 0, axis=-1)).astype(np.int64)


class VecEnvTest(unittest.TestCase):
    def test_the_registry_and_the_sizes_of_section_1_4(self):
        names = [e[0] for e in grdc.envs()]
        self.assertIn("pp", names)
        self.assertIn("zerg_20_vs_23", names)
        env = grdc.VecEnv("protoss_5_vs_5", 4, seed=1)
        self.assertEqual((env.n_agents, env.n_actions, env.obs_dim, env.state_dim), (5, 11, 92, 130))
        out = env.reset()
        shapes = {k: v.shape for k, v in out.items()}
        self.assertEqual(shapes["obs"], (4, 5, 92))
        self.assertEqual(shapes["state"], (4, 130))
        self.assertEqual(shapes["avail"], (4, 5, 11))
        self.assertEqual(shapes["reward"], (4,))
        self.assertEqual(shapes["agent_reward"], (4, 5))
        self.assertEqual(out["agent_reward"].dtype, np.float32)
        self.assertEqual(out["obs"].dtype, np.float32)
        self.assertEqual(out["terminated"].dtype, np.bool_)

    def test_a_seed_gives_the_same_episodes_and_a_snapshot_restores_them(self):
        a, b = grdc.VecEnv("pp", 3, seed=5), grdc.VecEnv("pp", 3, seed=5)
        oa, ob = a.reset(), b.reset()
        np.testing.assert_array_equal(oa["obs"], ob["obs"])
        snap, at_snap = a.snapshot(), oa["obs"].copy()
        actions, observed = [], []
        for _ in range(30):
            acts = a.scripted_actions()
            np.testing.assert_array_equal(acts, b.scripted_actions())
            oa, ob = a.step(acts), b.step(acts)
            np.testing.assert_array_equal(oa["obs"], ob["obs"])
            actions.append(acts)
            observed.append((oa["obs"].copy(), oa["reward"].copy()))
        self.assertTrue(np.all(np.isfinite(np.array([r for _, r in observed]))))
        # The same actions from the restored snapshot give the same steps again.
        a.restore(snap)
        np.testing.assert_array_equal(a.outputs()["obs"], at_snap)
        for acts, (obs, reward) in zip(actions, observed):
            out = a.step(acts)
            np.testing.assert_array_equal(out["obs"], obs)
            np.testing.assert_array_equal(out["reward"], reward)
        other = grdc.VecEnv("pp", 3, seed=6).reset()["obs"]
        self.assertFalse(np.array_equal(grdc.VecEnv("pp", 3, seed=5).reset()["obs"], other))

    def test_episodes_end_with_their_summary(self):
        env = grdc.VecEnv("zerg_5_vs_5", 8, seed=2)
        env.reset()
        ended = []
        for _ in range(150):
            out = env.step(env.scripted_actions("focus_fire"))
            ended += env.finished()
            done = out["terminated"] | out["truncated"]
            self.assertEqual(int(done.sum()), len(env.finished()))
        self.assertGreater(len(ended), 0)
        e = ended[0]
        self.assertEqual(set(e) - {"stats"}, {"env_index", "episode_return", "length", "won", "truncated"})
        self.assertIn("allies_alive", e["stats"])
        frame = json.loads(env.replay_frame(0))
        self.assertEqual(len(frame["units"]), 10)

    def test_bad_input_is_a_value_error_that_names_it(self):
        with self.assertRaisesRegex(ValueError, "unknown environment `nosuch`"):
            grdc.VecEnv("nosuch")
        with self.assertRaisesRegex(ValueError, "n_units"):
            grdc.VecEnv("protoss_5_vs_5", params={"n_units": 0})
        with self.assertRaisesRegex(ValueError, "unknown field `nosuch`"):
            grdc.VecEnv("protoss_5_vs_5", params={"nosuch": 1})
        env = grdc.VecEnv("protoss_5_vs_5", 2, seed=0)
        env.reset()
        with self.assertRaisesRegex(ValueError, r"shape \[2, 4\], expected \[2, 5\]"):
            env.step(np.zeros((2, 4), dtype=np.int64))
        with self.assertRaisesRegex(ValueError, r"actions\[1, 2\] = -1"):
            acts = np.zeros((2, 5), dtype=np.int64)
            acts[1, 2] = -1
            env.step(acts)
        with self.assertRaisesRegex(ValueError, "integer numpy array"):
            env.step(np.zeros((2, 5), dtype=np.float32))
        with self.assertRaisesRegex(ValueError, "action 10 of agent 0 in env 0 is not available"):
            env.step(np.full((2, 5), 10, dtype=np.int64))  # attack a target out of range
        with self.assertRaisesRegex(
            ValueError, "policy: unknown policy `nosuch`; the policies of environment `protoss_5_vs_5` are random, focus_fire"
        ):
            env.scripted_actions("nosuch")
        with self.assertRaisesRegex(ValueError, "num_envs: an integer from 1 to 1048576 expected, got 0"):
            grdc.VecEnv("pp", 0)
        with self.assertRaisesRegex(ValueError, r'params\["x"\]: set is not'):
            grdc.VecEnv("pp", params={"x": {1}})
        loop = []
        loop.append(loop)
        with self.assertRaisesRegex(ValueError, r'params\["unit_types"\]: lists and dicts nested'):
            grdc.VecEnv("protoss_5_vs_5", params={"unit_types": loop})
        with self.assertRaisesRegex(ValueError, r'params\["tick_loops"\] = 18446744073709551616'):
            grdc.VecEnv("protoss_5_vs_5", params={"tick_loops": 2**64})
        with self.assertRaisesRegex(ValueError, "params: key 1 is not a str"):
            grdc.VecEnv("pp", params={1: 2})
        with self.assertRaisesRegex(ValueError, "num_envs: an integer from 1 to 1048576 expected, got 1000000000"):
            grdc.VecEnv("zerg_20_vs_23", 10**9)
        # What was passed instead of a [B, N] integer array is named.
        with self.assertRaisesRegex(ValueError, r"dtype int64 and shape \(10,\)"):
            env.step(np.zeros(10, dtype=np.int64))
        with self.assertRaisesRegex(ValueError, r"dtype float32 and shape \(2, 5\)"):
            env.step(np.zeros((2, 5), dtype=np.float32))
        with self.assertRaisesRegex(ValueError, r"actions\[0, 0\] = 18446744073709551615 is not"):
            env.step(np.full((2, 5), 2**64 - 1, dtype=np.uint64))
        with self.assertRaisesRegex(ValueError, "got list"):
            env.step([[0] * 5] * 2)
        # Every integer dtype is an action array.
        for dtype in (np.int8, np.int16, np.uint16, np.uint64):
            env.step(np.ones((2, 5), dtype=dtype))

    def test_actions_of_every_byte_order_and_alignment_are_read(self):
        # Big-endian arrays (read from a buffer or a file) and misaligned ones (a view at an
        # odd byte offset) step exactly as the native array of the same values.
        env, twin = grdc.VecEnv("protoss_5_vs_5", 2, seed=3), grdc.VecEnv("protoss_5_vs_5", 2, seed=3)
        out, _ = env.reset(), twin.reset()

        def misaligned(values, dtype):
            """`values` in an array of `dtype` one byte past an aligned buffer's start."""
            raw = np.zeros(values.size * np.dtype(dtype).itemsize + 1, np.uint8)
            odd = raw[1:].view(dtype).reshape(values.shape)
            odd[...] = values
            return odd

        for dtype in (np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64):
            native = np.dtype(dtype)
            variants = [
                lambda good: good.astype(native.newbyteorder("S")),
                lambda good: good.astype(native.newbyteorder(">")),
                lambda good: misaligned(good, native),
                lambda good: misaligned(good, native.newbyteorder("S")),
            ]
            if native.itemsize > 1:
                self.assertFalse(misaligned(np.zeros(3), native).flags.aligned)
            for variant in variants:
                good = last_available(out["avail"]).astype(dtype)
                acts = variant(good)
                out, other = env.step(acts), twin.step(good)
                for k in out:
                    np.testing.assert_array_equal(out[k], other[k], err_msg=f"{acts.dtype} {k}")
        bad = np.full((2, 5), -1, dtype=">i8")
        with self.assertRaisesRegex(ValueError, r"actions\[0, 0\] = -1 is not an action index"):
            env.step(bad)
        with self.assertRaisesRegex(ValueError, r"actions: shape \[2, 4\], expected \[2, 5\]"):
            env.step(np.zeros((2, 4), dtype=">u4"))
        with self.assertRaisesRegex(ValueError, r"got an array of dtype >f4 and shape \(2, 5\)"):
            env.step(np.zeros((2, 5), dtype=">f4"))

    def test_integer_arguments_are_integers_in_their_range(self):
        for kwargs, says in [
            ({"num_envs": -1}, "num_envs: an integer from 1 to 1048576 expected, got -1"),
            ({"num_envs": True}, "num_envs: an integer from 1 to 1048576 expected, got True"),
            ({"num_envs": 2.0}, "num_envs: an integer from 1 to 1048576 expected, got 2.0"),
            ({"num_envs": 2**64}, "num_envs: an integer from 1 to 1048576 expected, got 18446744073709551616"),
            ({"seed": -1}, "seed: an integer from 0 to 18446744073709551615 expected, got -1"),
            ({"seed": 2**64}, "seed: an integer from 0 to 18446744073709551615 expected, got 18446744073709551616"),
            ({"seed": np.True_}, f"seed: an integer from 0 to 18446744073709551615 expected, got {np.True_!r}"),
            ({"seed": "3"}, "seed: an integer from 0 to 18446744073709551615 expected, got '3'"),
        ]:
            with self.assertRaises(ValueError) as caught:
                grdc.VecEnv("pp", **kwargs)
            self.assertEqual(str(caught.exception), says)
        with self.assertRaisesRegex(ValueError, "seed: an integer from 0 to 18446744073709551615 expected, got -1"):
            grdc.MultiAgentEnv("pp", seed=-1)
        # Numpy integers are integers: the same envs as from Python ints.
        a, b = grdc.VecEnv("pp", np.int64(2), seed=np.uint64(2**64 - 1)), grdc.VecEnv("pp", 2, seed=2**64 - 1)
        self.assertEqual((a.num_envs, a.seed), (2, 2**64 - 1))
        self.assertEqual(a.snapshot(), b.snapshot())
        for bad in (-1, 2, True, 1.0):
            with self.assertRaises(ValueError) as caught:
                a.replay_frame(bad)
            self.assertEqual(str(caught.exception), f"index: an integer from 0 to 1 expected, got {bad!r}")
        json.loads(a.replay_frame(np.int8(1)))

    def test_params_take_numpy_scalars_and_tuples(self):
        plain = {"tick_loops": 2, "action_mask": True, "start_positions_p": 0.25, "unit_types": ["stalker", "zealot"], "weights": [0.5, 0.5]}
        numpy_ = {
            "tick_loops": np.int64(2),
            "action_mask": np.True_,
            "start_positions_p": np.float32(0.25),
            "unit_types": ("stalker", np.str_("zealot")),
            "weights": (np.float64(0.5), 0.5),
        }
        a, b = grdc.VecEnv("protoss_5_vs_5", 2, seed=1, params=plain), grdc.VecEnv("protoss_5_vs_5", 2, seed=1, params=numpy_)
        self.assertEqual(a.snapshot(), b.snapshot())
        out, other = a.reset(), b.reset()
        for _ in range(10):
            out, other = a.step(last_available(out["avail"])), b.step(last_available(other["avail"]))
            np.testing.assert_array_equal(out["obs"], other["obs"])
        with self.assertRaisesRegex(ValueError, r'params\["tick_loops"\] = 18446744073709551615: not a 64-bit integer'):
            grdc.VecEnv("protoss_5_vs_5", params={"tick_loops": np.uint64(2**64 - 1)})
        with self.assertRaisesRegex(ValueError, r'params\["tick_loops"\]: complex is not a bool, int, float, str, list, tuple or dict'):
            grdc.VecEnv("protoss_5_vs_5", params={"tick_loops": 2j})

    def test_a_snapshot_of_other_parameters_or_edited_out_of_range_is_refused(self):
        default = grdc.VecEnv("protoss_5_vs_5", 1, seed=2)
        out = default.reset()
        for _ in range(3):
            out = default.step(last_available(out["avail"]))
        snap = default.snapshot()
        twice = grdc.VecEnv("protoss_5_vs_5", 1, seed=2, params={"tick_loops": 2})
        before = twice.snapshot()
        with self.assertRaisesRegex(ValueError, "its envs have other parameters: tick_loops = 1 in the snapshot, 2 here"):
            twice.restore(snap)
        # Without the record (as the Rust API writes a snapshot) the units' constants tell.
        unrecorded = json.loads(snap)
        del unrecorded["params_toml"]
        with self.assertRaisesRegex(ValueError, "per-tick constants are those of tick_loops = 1, this scenario has tick_loops = 2"):
            twice.restore(json.dumps(unrecorded).encode())
        shorter = grdc.VecEnv("protoss_5_vs_5", 1, seed=2, params={"episode_limit": 100})
        with self.assertRaisesRegex(ValueError, "episode_limit = 200 in the snapshot, 100 here"):
            shorter.restore(snap)
        # The preset's value given explicitly is the same configuration.
        grdc.VecEnv("protoss_5_vs_5", 1, params={"tick_loops": 1}).restore(snap)
        state = json.loads(snap)["slots"][0]["state"]
        ally = state["kind"].index("stalker") if "stalker" in state["kind"][:5] else 0
        for field, value, says in [
            ("health", -50, r"unit %d \(ally \w+\) is alive with health -50, outside \(0, " % ally),
            ("health", 1e30, r"unit %d \(ally \w+\) is alive with health 1000000000000000000000000000000, outside" % ally),
            ("x", 1e6, r"unit %d \(ally \w+\): x = 1000000 is outside \[0, 31.999998\]" % ally),
            ("kind", "marine", r"kind\[%d\] = marine, a terran unit" % ally),
            ("step", 10**6, r"game_loop = 24 after step = 1000000"),
        ]:
            edited = json.loads(snap)
            target = edited["slots"][0]["state"]
            if isinstance(target[field], list):
                target[field][ally] = value
            else:
                target[field] = value
            env = grdc.VecEnv("protoss_5_vs_5", 1, seed=2)
            kept = env.snapshot()
            with self.assertRaisesRegex(ValueError, "state of env 0 does not fit this configuration: " + says):
                env.restore(json.dumps(edited).encode())
            self.assertEqual(env.snapshot(), kept, f"{field}: a refused snapshot changes nothing")
        # A step count edited with its game loops is held to the episode limit.
        edited = json.loads(snap)
        edited["slots"][0]["state"].update(step=10**6, game_loop=8 * 10**6)
        with self.assertRaisesRegex(ValueError, "step = 1000000 does not fit an episode Running with episode_limit = 200"):
            grdc.VecEnv("protoss_5_vs_5", 1, seed=2).restore(json.dumps(edited).encode())
        self.assertEqual(twice.snapshot(), before)

    def test_reset_with_a_seed_is_a_new_env_of_that_seed(self):
        for name, params in [("pp", None), ("zerg_5_vs_5", {"faithful_quirks": True, "tick_loops": 2})]:
            env = grdc.VecEnv(name, 3, seed=1, params=params)
            out = env.reset()
            for _ in range(30):
                out = env.step(env.scripted_actions())
            fresh = grdc.VecEnv(name, 3, seed=7, params=params)
            got, want = env.reset(seed=7), fresh.reset()
            self.assertEqual(env.seed, 7)
            for k in want:
                np.testing.assert_array_equal(got[k], want[k], err_msg=f"{name} {k}")
            self.assertEqual(env.snapshot(), fresh.snapshot())
            for _ in range(40):
                acts = env.scripted_actions()
                np.testing.assert_array_equal(acts, fresh.scripted_actions())
                got, want = env.step(acts), fresh.step(acts)
                for k in want:
                    np.testing.assert_array_equal(got[k], want[k], err_msg=f"{name} {k}")
            # Into `out`, and a numpy seed; a bad seed changes nothing.
            self.assertIs(env.reset(got, seed=np.uint8(7)), got)
            np.testing.assert_array_equal(got["obs"], grdc.VecEnv(name, 3, seed=7, params=params).reset()["obs"])
            kept = env.snapshot()
            for bad in (-1, 2**64, True, 1.5):
                with self.assertRaisesRegex(ValueError, "seed: an integer from 0 to 18446744073709551615"):
                    env.reset(seed=bad)
            self.assertEqual((env.snapshot(), env.seed), (kept, 7))

    def test_a_closed_env_refuses_every_use(self):
        with grdc.VecEnv("pp", 2, seed=0) as env:
            out = env.reset()
            self.assertFalse(env.closed)
        self.assertTrue(env.closed)
        calls = [
            lambda: env.reset(),
            lambda: env.step(np.zeros((2, 4), np.int64)),
            lambda: env.outputs(),
            lambda: env.scripted_actions(),
            lambda: env.snapshot(),
            lambda: env.n_agents,
            lambda: env.replay_frame(0),
            lambda: env.finished(),
            lambda: __import__("pickle").dumps(env),
            lambda: env.__enter__(),
        ]
        for call in calls:
            with self.assertRaisesRegex(RuntimeError, r'this VecEnv \("pp"\) is closed'):
                call()
        env.close()  # again: nothing happens
        self.assertEqual(repr(env), '<closed VecEnv("pp", num_envs=2, seed=0)>')
        self.assertEqual(env.seed, 0)
        # An exception leaves the block closing the env, and propagates.
        with self.assertRaises(KeyError):
            with grdc.VecEnv("pp") as other:
                raise KeyError("x")
        self.assertTrue(other.closed)

    def test_the_docstrings_cover_the_constructor_and_every_refusal(self):
        self.assertEqual(grdc.VecEnv.__text_signature__, "(name, num_envs=1, seed=0, params=None)")
        for word in ("num_envs", "seed", "params", "1048576", "ValueError", "close()"):
            self.assertIn(word, grdc.VecEnv.__doc__)
        for word in ("byte", "misaligned", "shape", "action index", "avail", "C-contiguous", "closed"):
            self.assertIn(word, grdc.VecEnv.step.__doc__)
        self.assertIn("seed", grdc.VecEnv.reset.__doc__)
        for method in ("reset", "step", "get_obs", "get_obs_agent", "get_obs_size", "get_state", "get_state_size",
                       "get_avail_actions", "get_avail_agent_actions", "get_total_actions", "get_env_info",
                       "get_stats", "close", "seed", "render", "save_replay", "n_agents", "episode_limit"):
            self.assertTrue(getattr(grdc.MultiAgentEnv, method).__doc__, method)

    def test_a_snapshot_that_does_not_fit_is_refused_and_the_env_steps_on(self):
        small = grdc.VecEnv("protoss_5_vs_5", 1, params={"n_units": 3, "n_enemies": 3})
        env, twin = grdc.VecEnv("protoss_5_vs_5", 1), grdc.VecEnv("protoss_5_vs_5", 1)
        with self.assertRaisesRegex(
            ValueError, "n_enemies = 3 in the snapshot, 5 here; n_units = 3 in the snapshot, 5 here"
        ):
            env.restore(small.snapshot())
        # A snapshot without the record of its parameters (as the Rust API writes one) is
        # refused by its states.
        unrecorded = json.loads(small.snapshot())
        del unrecorded["params_toml"]
        with self.assertRaisesRegex(ValueError, r"`kind` holds 6 values, expected 10"):
            env.restore(json.dumps(unrecorded).encode())
        out, other = env.reset(), twin.reset()
        for _ in range(20):
            out, other = env.step(last_available(out["avail"])), twin.step(last_available(other["avail"]))
            np.testing.assert_array_equal(out["obs"], other["obs"])

    def test_out_reuses_the_arrays_and_a_bad_out_changes_nothing(self):
        a, b = grdc.VecEnv("protoss_10_vs_10", 2, seed=4), grdc.VecEnv("protoss_10_vs_10", 2, seed=4)
        out = a.reset()
        obs_id = id(out["obs"])
        fresh = b.reset()
        for _ in range(25):
            acts = a.scripted_actions()
            self.assertIs(a.step(acts, out), out)
            fresh = b.step(b.scripted_actions())
            self.assertEqual(id(out["obs"]), obs_id)
            for k in fresh:
                np.testing.assert_array_equal(out[k], fresh[k], err_msg=k)
        snap = a.snapshot()
        acts = a.scripted_actions()
        for key, bad, msg in [
            ("obs", np.zeros((2, 10, 3), np.float32), r'out\["obs"\]: shape \[2, 10, 3\]'),
            ("state", out["state"].astype(np.float64), r'out\["state"\]: a float32 numpy array expected, got an array of dtype float64'),
            ("terminated", out["terminated"].astype(np.int8), r'out\["terminated"\]: a bool numpy array expected, got an array of dtype int8'),
            ("reward", list(out["reward"]), r'out\["reward"\]: a float32 numpy array expected, got list'),
            ("obs", np.asfortranarray(out["obs"]), r'out\["obs"\]: not C-contiguous'),
            ("reward", np.zeros(9, np.uint8)[1:].view(np.float32), r'out\["reward"\]: misaligned'),
        ]:
            broken = dict(out)
            broken[key] = bad
            with self.assertRaisesRegex(ValueError, msg):
                a.step(acts, broken)
        frozen = dict(out)
        frozen["reward"] = out["reward"].copy()
        frozen["reward"].flags.writeable = False
        with self.assertRaisesRegex(ValueError, r'out\["reward"\]'):
            a.step(acts, frozen)
        missing = {k: v for k, v in out.items() if k != "alive"}
        with self.assertRaisesRegex(ValueError, r'out\["alive"\]: missing'):
            a.step(acts, missing)
        # One array under two keys would end up holding the later output only.
        shared = dict(out)
        shared["final_obs"] = out["obs"]
        with self.assertRaisesRegex(ValueError, r'out\["final_obs"\]: shares memory with'):
            a.step(acts, shared)
        self.assertEqual(a.snapshot(), snap, "a refused out leaves the envs as they were")

    def test_a_second_thread_is_refused_while_a_step_runs(self):
        import threading

        env = grdc.VecEnv("zerg_20_vs_23", 256, seed=0)
        env.reset()
        errors, stop = [], threading.Event()

        def poke():
            while not stop.is_set():
                try:
                    env.n_agents
                except RuntimeError as e:
                    errors.append(str(e))
                    return

        t = threading.Thread(target=poke)
        t.start()
        for _ in range(20):
            acts = env.scripted_actions()
            env.step(acts)
        stop.set()
        t.join(timeout=30)
        self.assertFalse(t.is_alive(), "no deadlock")
        self.assertTrue(errors, "the other thread met a running step")
        self.assertTrue(all("in use by another thread" in e for e in errors), errors)

    def test_a_pickled_copy_continues_identically(self):
        import copy
        import pickle

        for name, params in [("pp", None), ("protoss_5_vs_5", {"tick_loops": 2})]:
            env = grdc.VecEnv(name, 3, seed=4, params=params)
            out = env.reset()
            for _ in range(5):
                out = env.step(last_available(out["avail"]))
            env.scripted_actions()
            copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
            for c in copies:
                self.assertEqual((c.name, c.num_envs, c.seed), (name, 3, 4))
                np.testing.assert_array_equal(c.outputs()["obs"], out["obs"])
            a = env.scripted_actions()
            for c in copies:
                np.testing.assert_array_equal(c.scripted_actions(), a, err_msg=name)
            for _ in range(40):
                acts = last_available(out["avail"])
                out = env.step(acts)
                for c in copies:
                    o = c.step(acts)
                    for k in out:
                        np.testing.assert_array_equal(o[k], out[k], err_msg=f"{name} {k}")
        # The copy is built from the parameters as given then, not from the caller's dict
        # (or its lists) changed since.
        params = {"unit_types": ["stalker", "zealot"], "weights": [0.5, 0.5]}
        env = grdc.VecEnv("protoss_5_vs_5", 2, seed=1, params=params)
        params["weights"][0] = 0.9
        twin = pickle.loads(pickle.dumps(env))
        out, other = env.reset(), twin.reset()
        for _ in range(150):
            out, other = env.step(last_available(out["avail"])), twin.step(last_available(other["avail"]))
            np.testing.assert_array_equal(out["obs"], other["obs"])
        # Before its first reset a copy returns the same first episodes.
        fresh = grdc.VecEnv("cn", 2, seed=5, params={"vision_radius": 0.5})
        twin = pickle.loads(pickle.dumps(fresh))
        np.testing.assert_array_equal(twin.reset()["obs"], fresh.reset()["obs"])
        np.testing.assert_array_equal(twin.reset()["obs"], fresh.reset()["obs"])

    def test_each_side_of_simple_tag_gets_its_own_reward(self):
        # MPE2's simple_tag: 3 adversaries with the team reward (10 per contact), the prey
        # -10 per contact less its bound penalty; a cooperative task gives every agent the
        # team reward.
        env = grdc.VecEnv("simple_tag", 8, seed=2)
        out = env.reset()
        rng = np.random.default_rng(1)
        caught = False
        for _ in range(200):
            out = env.step(rng.integers(0, 5, size=(8, 4)))
            own, team = out["agent_reward"], out["reward"]
            np.testing.assert_array_equal(own[:, :3], np.repeat(team[:, None], 3, axis=1))
            hit = team > 0
            caught |= bool(hit.any())
            self.assertTrue(np.all(own[hit, 3] <= -team[hit] + 1e-5), (own[hit], team[hit]))
        self.assertTrue(caught, "no contact in 200 random steps")
        coop = grdc.VecEnv("protoss_5_vs_5", 2, seed=0)
        out = coop.reset()
        for _ in range(30):
            out = coop.step(last_available(out["avail"]))
            np.testing.assert_array_equal(out["agent_reward"], np.repeat(out["reward"][:, None], 5, axis=1))

    def test_params_override_the_preset(self):
        env = grdc.VecEnv("protoss_5_vs_5", 1, seed=0, params={"episode_limit": 7, "tick_loops": 2})
        self.assertEqual(env.episode_limit, 7)

    @unittest.skipIf(ROLLOUT is None, "no rollout file given")
    def test_write_the_rollout_python_rs_repeats_in_rust(self):
        env = grdc.VecEnv("zerg_5_vs_5", 3, seed=7, params={"tick_loops": 2})
        out = env.reset()
        chunks = [out["obs"].tobytes(), out["state"].tobytes()]
        for _ in range(40):
            out = env.step(last_available(out["avail"]))
            chunks += [out["obs"].tobytes(), out["state"].tobytes(), out["reward"].tobytes()]
        with open(ROLLOUT, "wb") as f:
            f.write(b"".join(chunks))


class MultiAgentEnvTest(unittest.TestCase):
    def test_the_smac_interface(self):
        env = grdc.MultiAgentEnv("terran_5_vs_5", seed=3)
        info = env.get_env_info()
        self.assertEqual(info["n_agents"], 5)
        self.assertEqual(info["obs_shape"], env.get_obs_size())
        self.assertEqual(info["state_shape"], env.get_state_size())
        obs, state = env.reset()
        self.assertEqual(len(obs), 5)
        self.assertEqual(state.shape, (info["state_shape"],))
        rng = np.random.default_rng(0)
        total, steps, terminated = 0.0, 0, False
        while not terminated:
            avail = np.array(env.get_avail_actions())
            self.assertEqual(avail.shape, (5, info["n_actions"]))
            acts = [rng.choice(np.flatnonzero(a)) for a in avail]
            reward, terminated, step_info = env.step(acts)
            if not terminated:
                self.assertEqual(step_info, {"battle_won": False}, "SMAC's info of every step")
            total += reward
            steps += 1
        self.assertLessEqual(steps, info["episode_limit"])
        self.assertIn("battle_won", step_info)
        # SMACv2's default `continuing_episode = False` writes no `episode_limit`.
        self.assertNotIn("episode_limit", step_info)
        self.assertEqual(env.get_avail_agent_actions(0), [1] + [0] * (info["n_actions"] - 1))
        with self.assertRaises(RuntimeError):
            env.step([0] * 5)
        env.reset()
        # One action per agent, as a flat sequence: other shapes are refused as given.
        for bad, shown in (([1] * 4, r"\(4,\)"), (np.ones((5, 1), np.int64), r"\(5, 1\)"),
                           (np.ones((1, 5), np.int64), r"\(1, 5\)"), (1, r"\(\)")):
            with self.assertRaisesRegex(ValueError, rf"actions: shape {shown}, expected \(5,\)"):
                env.step(bad)
        env.step([1] * 5)

    def test_actions_numpy_cannot_take_whole_are_read_one_by_one(self):
        class DeviceTensor:
            """Like a CUDA tensor: no numpy conversion, but indexable integers."""

            def __init__(self, values):
                self.values = values

            def __array__(self, *args, **kwargs):
                raise TypeError("can't convert cuda:0 device type tensor to numpy")

            def __iter__(self):
                return iter(self.values)

            def __len__(self):
                return len(self.values)

        env, twin = grdc.MultiAgentEnv("pp3", seed=1), grdc.MultiAgentEnv("pp3", seed=1)
        env.reset()
        twin.reset()
        for t in range(5):
            acts = [t % 5, (t + 1) % 5, (t + 2) % 5]
            self.assertEqual(env.step(DeviceTensor(acts)), twin.step(acts))
        # A float is refused, not truncated, as it is from an array.
        with self.assertRaisesRegex(ValueError, "integers expected, got 1.7"):
            env.step(DeviceTensor([1.7, 0, 0]))
        with self.assertRaisesRegex(ValueError, r"actions\[0, 0\] = 9223372036854775808 is not"):
            env.step(np.full(3, 2**63, dtype=np.uint64))
        # A big-endian array (read from a buffer) is an integer array too.
        big = np.array([1, 2, 3], dtype=">i8")
        self.assertEqual(env.step(big), twin.step([1, 2, 3]))
        # A device tensor's shape is checked before its elements are read: (3, 1) would
        # read as three actions, (1, 3) not at all.
        for shape in ((3, 1), (1, 3)):
            column = DeviceTensor([[0]] * 3)
            column.shape = shape
            with self.assertRaisesRegex(ValueError, rf"actions: shape \({shape[0]}, {shape[1]}\), expected \(3,\)"):
                env.step(column)
        with self.assertRaisesRegex(ValueError, r"actions: shape \(0,\), expected \(3,\)"):
            env.step([])

    def test_the_observations_are_copies(self):
        env = grdc.MultiAgentEnv("protoss_5_vs_5", seed=0)
        env.reset()
        obs, agent, state = env.get_obs(), env.get_obs_agent(1), env.get_state()
        want = (np.array(obs), agent.copy(), state.copy())
        obs[0][:] = 99.0
        agent[:] = 99.0
        state[:] = 99.0
        np.testing.assert_array_equal(np.array(env.get_obs()), want[0])
        np.testing.assert_array_equal(env.get_obs_agent(1), want[1])
        np.testing.assert_array_equal(env.get_state(), want[2])

    def test_get_stats_counts_the_battles_as_smac_does(self):
        env = grdc.MultiAgentEnv("protoss_5_vs_5", seed=4, params={"episode_limit": 30}, continuing_episode=True)
        self.assertEqual(
            env.get_stats(),
            {"battles_won": 0, "battles_game": 0, "battles_draw": 0, "win_rate": 0.0, "timeouts": 0, "restarts": 0},
        )
        def last_action_episode(env):
            # One episode of each agent's last available action; its final info.
            env.reset()
            terminated = False
            while not terminated:
                acts = [int(np.flatnonzero(a)[-1]) for a in env.get_avail_actions()]
                _, terminated, info = env.step(acts)
            return info

        won = timeouts = 0
        for _ in range(6):
            info = last_action_episode(env)
            won += info["battle_won"]
            timeouts += info["episode_limit"]
        env.reset()
        env.step([1] * 5)
        env.reset()  # an episode cut short by reset() is no game
        stats = env.get_stats()
        self.assertEqual(stats, {"battles_won": won, "battles_game": 6, "battles_draw": timeouts,
                                 "win_rate": won / 6, "timeouts": timeouts, "restarts": 0})
        self.assertGreater(timeouts, 0)
        # Without `continuing_episode` the same episodes count the same timeouts, with no
        # `episode_limit` in their info.
        plain = grdc.MultiAgentEnv("protoss_5_vs_5", seed=4, params={"episode_limit": 30})
        for _ in range(6):
            self.assertNotIn("episode_limit", last_action_episode(plain))
        self.assertEqual(plain.get_stats()["timeouts"], timeouts)

    def test_a_closed_env_refuses_every_use(self):
        env = grdc.MultiAgentEnv("pp", seed=0)
        env.reset()
        env.close()
        env.close()
        for call in (env.reset, lambda: env.step([0, 0, 0, 0]), env.get_obs, env.get_state, env.get_avail_actions,
                     env.get_env_info, env.get_stats, env.seed, lambda: env.get_obs_agent(0), env.get_obs_size):
            with self.assertRaisesRegex(RuntimeError, "this MultiAgentEnv is closed"):
                call()

    def test_misaligned_and_big_endian_actions_are_read(self):
        env, twin = grdc.MultiAgentEnv("pp3", seed=1), grdc.MultiAgentEnv("pp3", seed=1)
        env.reset()
        twin.reset()
        odd = np.zeros(3 * 8 + 1, np.uint8)[1:].view(np.int64)
        odd[:] = [1, 2, 3]
        self.assertEqual(env.step(odd), twin.step([1, 2, 3]))
        self.assertEqual(env.step(odd.astype(">u2")), twin.step([1, 2, 3]))

    def test_agent_indices_are_checked_and_reset_comes_first(self):
        env = grdc.MultiAgentEnv("protoss_5_vs_5", seed=0)
        with self.assertRaisesRegex(RuntimeError, r"call reset\(\) first"):
            env.get_obs()
        env.reset()
        for bad in (-1, 5):
            with self.assertRaisesRegex(IndexError, f"agent_id {bad} is out of range for 5 agents"):
                env.get_obs_agent(bad)
            with self.assertRaises(IndexError):
                env.get_avail_agent_actions(bad)
        with self.assertRaises(TypeError):
            env.get_obs_agent(1.0)
        np.testing.assert_array_equal(env.get_obs_agent(np.int64(4)), env.get_obs()[4])

    def test_the_episodes_are_those_of_a_vec_env_of_the_same_seed(self):
        # After an episode ends, reset() plays the episode the auto-reset started, as the
        # VecEnv (and `grdc train`) does.
        env, vec = grdc.MultiAgentEnv("terran_5_vs_5", seed=6), grdc.VecEnv("terran_5_vs_5", 1, seed=6)
        out = vec.reset()
        for episode in range(3):
            obs, state = env.reset()
            np.testing.assert_array_equal(np.array(obs), out["obs"][0], err_msg=f"episode {episode}")
            np.testing.assert_array_equal(state, out["state"][0])
            terminated = False
            while not terminated:
                acts = last_available(out["avail"])
                reward, terminated, _ = env.step(acts[0])
                out = vec.step(acts)
                self.assertEqual(reward, float(out["reward"][0]))

    def test_a_pickled_env_continues_identically(self):
        import pickle

        env = grdc.MultiAgentEnv("zerg_5_vs_5", seed=2)
        env.reset()
        first = [int(np.flatnonzero(a)[-1]) for a in env.get_avail_actions()]
        env.step(first)
        twin = pickle.loads(pickle.dumps(env))
        terminated = False
        while not terminated:
            acts = [int(np.flatnonzero(a)[-1]) for a in env.get_avail_actions()]
            self.assertEqual(twin.get_avail_actions(), env.get_avail_actions())
            reward, terminated, info = env.step(acts)
            self.assertEqual(twin.step(acts), (reward, terminated, info))
            np.testing.assert_array_equal(twin.get_state(), env.get_state())


def import_pettingzoo():
    """`grdc.pettingzoo`, or a skip when PettingZoo is not installed (a failure under
    GRDC_REQUIRE_PYTHON=1, which CI sets after installing it)."""
    try:
        import grdc.pettingzoo as gpz
    except ImportError as e:
        if os.environ.get("GRDC_REQUIRE_PYTHON") == "1":
            raise
        raise unittest.SkipTest(f"PettingZoo is not installed: {e}")
    return gpz


class PettingZooTest(unittest.TestCase):
    def setUp(self):
        self.gpz = import_pettingzoo()

    def test_pettingzoos_own_api_tests_pass(self):
        from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test

        for name in ["protoss_5_vs_5", "zerg_10_vs_11", "pp", "cn"]:
            with warnings.catch_warnings():
                # The tests report a wrong agent set or a revived agent as warnings.
                warnings.simplefilter("error")
                parallel_api_test(self.gpz.parallel_env(name, seed=1), num_cycles=400)
        # The parallel seed test draws from the unmasked action space: only where every action
        # is available. The AEC one draws with the observation's action mask.
        parallel_seed_test(lambda: self.gpz.parallel_env("pp"))
        for name in ["protoss_5_vs_5", "zerg_10_vs_11"]:
            seed_test(lambda: self.gpz.env(name), num_cycles=300)
        api_test(self.gpz.env("protoss_5_vs_5", seed=2), num_cycles=300)

    def test_a_run_of_episodes_is_the_vec_envs_and_the_dead_leave(self):
        name, params = "terran_5_vs_5", {"tick_loops": 2}
        pz = self.gpz.parallel_env(name, seed=9, params=params)
        vec = grdc.VecEnv(name, 1, seed=9, params=params)
        self.assertEqual(len(pz.possible_agents), 5)
        self.assertEqual(pz.state_space.shape, (vec.state_dim,))
        rng = np.random.default_rng(0)
        out = vec.reset()
        deaths = episodes = 0
        for _ in range(3):
            obs, infos = pz.reset()
            self.assertEqual(pz.agents, pz.possible_agents)
            np.testing.assert_array_equal(pz.state(), out["state"][0])
            while pz.agents:
                for agent in pz.agents:
                    i = pz.possible_agents.index(agent)
                    np.testing.assert_array_equal(obs[agent]["observation"], out["obs"][0, i])
                    np.testing.assert_array_equal(obs[agent]["action_mask"], out["avail"][0, i])
                    self.assertTrue(pz.observation_space(agent).contains(obs[agent]))
                actions = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in pz.agents}
                acts = np.zeros((1, 5), dtype=np.int64)
                for a, act in actions.items():
                    acts[0, pz.possible_agents.index(a)] = act
                live = pz.agents
                # As TorchRL sends them: an action for every agent, the dead included (ignored).
                sent = {**{a: 0 for a in pz.possible_agents}, **actions}
                obs, rewards, term, trunc, infos = pz.step(sent)
                out = vec.step(acts)
                self.assertEqual(set(rewards), set(live))
                self.assertTrue(all(r == float(out["reward"][0]) for r in rewards.values()))
                own = {a: float(out["agent_reward"][0, pz.possible_agents.index(a)]) for a in live}
                self.assertEqual(rewards, own)
                if out["terminated"][0] or out["truncated"][0]:
                    (episode,) = vec.finished()
                    self.assertEqual(pz.agents, [])
                    for a in live:  # cut by the limit: truncated, unless it died in that step
                        i = pz.possible_agents.index(a)
                        died = out["final_alive"][0, i] == 0
                        # SMAC's dead units have an all-zero observation.
                        self.assertEqual(died, not out["final_obs"][0, i].any())
                        self.assertEqual(term[a], not episode["truncated"] or died)
                        self.assertEqual(trunc[a], bool(episode["truncated"]) and not died)
                    self.assertTrue(all(i["battle_won"] == bool(episode["won"]) for i in infos.values()))
                    self.assertIn("allies_alive", infos[live[0]])
                    for a in live:  # the last observation of the episode; only the no-op left
                        i = pz.possible_agents.index(a)
                        np.testing.assert_array_equal(obs[a]["observation"], out["final_obs"][0, i])
                        self.assertEqual(obs[a]["action_mask"].tolist(), [1] + [0] * (vec.n_actions - 1))
                    episodes += 1
                else:
                    dead = [a for a in live if out["alive"][0, pz.possible_agents.index(a)] == 0]
                    self.assertEqual([a for a in live if term[a]], dead)
                    self.assertEqual(pz.agents, [a for a in live if a not in dead])
                    deaths += len(dead)
        self.assertEqual(episodes, 3)
        self.assertGreater(deaths, 0, "some agent died before its episode ended")
        # A seed restarts the stream: the same first observation as a new env of that seed.
        first, _ = pz.reset(seed=9)
        np.testing.assert_array_equal(
            first["agent_0"]["observation"], grdc.VecEnv(name, 1, seed=9, params=params).reset()["obs"][0, 0]
        )

    def test_a_pickled_env_continues_identically(self):
        import pickle

        pz = self.gpz.parallel_env("protoss_5_vs_5", seed=3)
        obs, _ = pz.reset()
        twin = pickle.loads(pickle.dumps(pz))
        while pz.agents:
            self.assertEqual(twin.agents, pz.agents)
            acts = {a: int(np.flatnonzero(obs[a]["action_mask"])[-1]) for a in pz.agents}
            got, want = twin.step(acts), pz.step(acts)
            obs = want[0]
            for g, w in zip(got, want):
                self.assertEqual(sorted(g), sorted(w))
            for agent, seen in want[0].items():
                np.testing.assert_array_equal(got[0][agent]["observation"], seen["observation"])
            self.assertEqual(got[1], want[1])

    def test_reset_with_a_seed_uses_the_parameters_as_given(self):
        params = {"unit_types": ["stalker", "zealot"], "weights": [0.5, 0.5]}
        pz = self.gpz.parallel_env("protoss_5_vs_5", seed=0, params=params)
        params["weights"][0] = 0.9
        fresh = self.gpz.parallel_env("protoss_5_vs_5", seed=4, params={"unit_types": ["stalker", "zealot"], "weights": [0.5, 0.5]})
        np.testing.assert_array_equal(pz.reset(seed=4)[0]["agent_0"]["observation"], fresh.reset()[0]["agent_0"]["observation"])
        np.testing.assert_array_equal(pz.state(), fresh.state())

    def test_the_prey_of_simple_tag_gets_its_own_reward(self):
        pz = self.gpz.parallel_env("simple_tag", seed=2)
        vec = grdc.VecEnv("simple_tag", 1, seed=2)
        pz.reset()
        out = vec.reset()
        rng = np.random.default_rng(3)
        differs = False
        while pz.agents:
            acts = rng.integers(0, 5, size=4)
            rewards = pz.step({a: int(acts[i]) for i, a in enumerate(pz.possible_agents)})[1]
            out = vec.step(acts[None])
            got = [rewards[a] for a in pz.possible_agents]
            self.assertEqual(got, [float(r) for r in out["agent_reward"][0]])
            differs |= got[3] != got[0]
        self.assertTrue(differs, "the prey's reward never differed from the adversaries'")

    def test_render_mode_spaces_action_forms_and_close(self):
        pz = self.gpz.parallel_env("protoss_5_vs_5", seed=0, render_mode=None)
        self.gpz.env("pp", render_mode=None)
        for mode in ("human", "rgb_array"):
            with self.assertRaisesRegex(ValueError, f"render_mode='{mode}': grdc envs have no render modes .* only None"):
                self.gpz.parallel_env("pp", render_mode=mode)
        self.assertEqual(set(pz.observation_spaces), set(pz.possible_agents))
        self.assertEqual(set(pz.action_spaces), set(pz.possible_agents))
        for a in pz.possible_agents:
            self.assertIs(pz.observation_spaces[a], pz.observation_space(a))
            self.assertIs(pz.action_spaces[a], pz.action_space(a))
        obs, _ = pz.reset()
        with self.assertRaisesRegex(ValueError, r"actions: a dict agent → action expected .* got list"):
            pz.step([1] * 5)
        # A 0-d integer array is an action, as `Discrete.contains` has it; a 0-d float is not.
        twin = self.gpz.parallel_env("protoss_5_vs_5", seed=0)
        twin.reset()
        self.assertTrue(pz.action_space("agent_0").contains(np.array(1)))
        with self.assertRaisesRegex(ValueError, r"agent_0: action array\(1\.\) is not an integer"):
            pz.step({**{a: 1 for a in pz.agents}, "agent_0": np.array(1.0)})
        got = pz.step({a: np.array(1, dtype=np.uint8) for a in pz.agents})
        want = twin.step({a: 1 for a in twin.agents})
        self.assertEqual(got[1], want[1])
        for agent in want[0]:
            np.testing.assert_array_equal(got[0][agent]["observation"], want[0][agent]["observation"])
        pz.close()
        pz.close()  # PettingZoo's wrappers may close twice
        for call in (pz.reset, lambda: pz.step({}), pz.state):
            with self.assertRaisesRegex(RuntimeError, "grdc_protoss_5_vs_5_v0.* is closed"):
                call()
        aec = self.gpz.env("pp")
        aec.reset()
        aec.close()
        aec.close()

    def test_bad_actions_are_value_errors_that_name_them(self):
        pz = self.gpz.parallel_env("protoss_5_vs_5", seed=0)
        with self.assertRaisesRegex(RuntimeError, "reset"):
            pz.step({})
        pz.reset()
        noop = {a: 1 for a in pz.agents}  # stop: always available to the living
        with self.assertRaisesRegex(ValueError, r"no action for live agent\(s\) \['agent_4'\]"):
            pz.step({a: 1 for a in pz.agents[:4]})
        with self.assertRaisesRegex(ValueError, r"action\(s\) for \['agent_9'\], no agent of this env"):
            pz.step({**noop, "agent_9": 0})
        with self.assertRaisesRegex(ValueError, "seed: an integer from 0 to 18446744073709551615 expected, got 1.7"):
            pz.reset(seed=1.7)
        for bad in (-1, "3", True, np.True_, 2**64):
            with self.assertRaisesRegex(ValueError, f"seed: an integer .* got {bad!r}"):
                pz.reset(seed=bad)
        self.assertEqual(str(pz), "grdc_protoss_5_vs_5_v0")
        with self.assertRaisesRegex(ValueError, "agent_0: action 10 is not available"):
            pz.step({**noop, "agent_0": 10})
        for bad in (11, -1):
            with self.assertRaisesRegex(ValueError, rf"agent_3: action {bad} is out of range 0\.\.10"):
                pz.step({**noop, "agent_3": bad})
        with self.assertRaisesRegex(ValueError, r"agent_1: action 1\.0 is not an integer"):
            pz.step({**noop, "agent_1": 1.0})
        with self.assertRaisesRegex(ValueError, "agent_2: action True is not an integer"):
            pz.step({**noop, "agent_2": True})
        with self.assertWarnsRegex(UserWarning, "grdc replay"):
            self.assertIsNone(pz.render())
        pz.step(noop)
        while pz.agents:
            pz.step({a: 1 for a in pz.agents})
        with self.assertRaisesRegex(RuntimeError, "the episode has ended"):
            pz.step({})

if __name__ == "__main__":
    unittest.main(verbosity=2)
