//! Python bindings of the grdc environments (`import grdc`): the registered particle tasks
//! and the SMACv2 combat simulator as a vectorised numpy API, for learners written in
//! Python (PyMARL, EPyMARL, BenchMARL, CleanRL-style scripts).
//!
//! `grdc.VecEnv(name, num_envs, seed, params)` wraps [`grdc_envs::make`]: the same envs,
//! presets, parameter checks, RNG streams and auto-reset as `grdc train`, so a seed gives
//! the same episodes in Python as in Rust. Outputs are numpy arrays in the layout of
//! [`grdc_envs::Outputs`] (`obs [B, N, O]`, `state [B, S]`, `avail [B, N, A]`, …), fresh
//! ones or copies into the arrays of an earlier call (`step(actions, out)`); a step runs
//! without the GIL. The pure-Python part of the package (`python/grdc/__init__.py`)
//! adds `grdc.MultiAgentEnv`, the SMAC/PyMARL method set over one env.
//!
//! Build and install: `pip install ./crates/grdc-py` (maturin), or see docs/python.md.

#![warn(missing_docs)]
// The standard streams only through `write!`, whose failure can be ignored: `print!` and
// `eprint!` panic on a closed pipe or a full disk.
#![deny(clippy::print_stdout, clippy::print_stderr)]

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use grdc_envs::{EnvError, EnvRng, Outputs, VecEnvApi, rng};
use numpy::{
    BorrowError, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArray2, PyReadwriteArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

/// An env error as the `ValueError` Python code expects for bad input.
fn value_error(e: EnvError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// How deep lists and dicts may nest in `params` (no env parameter nests more than twice;
/// a list that holds itself would nest without end).
const MAX_PARAM_DEPTH: usize = 16;

/// A Python value of an env parameter (`bool`, `int`, `float`, `str`, or a list or dict of
/// them, `depth` levels down) as TOML, the form the env registry checks.
fn toml_value(key: &str, v: &Bound<'_, PyAny>, depth: usize) -> PyResult<toml::Value> {
    if depth > MAX_PARAM_DEPTH {
        return Err(PyValueError::new_err(format!(
            "params[{key:?}]: lists and dicts nested deeper than {MAX_PARAM_DEPTH} levels (a \
             list that contains itself?)"
        )));
    }
    // `bool` first: it is a subclass of `int` in Python.
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        let i = v.extract::<i64>().map_err(|_| {
            PyValueError::new_err(format!(
                "params[{key:?}] = {}: not a 64-bit integer",
                v.str().map_or_else(|_| "?".into(), |s| s.to_string())
            ))
        })?;
        return Ok(toml::Value::Integer(i));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if let Ok(list) = v.cast::<PyList>() {
        let items = list.iter().map(|x| toml_value(key, &x, depth + 1)).collect::<PyResult<_>>()?;
        return Ok(toml::Value::Array(items));
    }
    if let Ok(dict) = v.cast::<PyDict>() {
        return Ok(toml::Value::Table(table(dict, depth + 1)?));
    }
    Err(PyValueError::new_err(format!(
        "params[{key:?}]: {} is not a bool, int, float, str, list or dict",
        v.get_type().name()?
    )))
}

/// `params` (a dict of env parameters, e.g. `{"tick_loops": 2}`) as a TOML table.
fn overrides(params: Option<&Bound<'_, PyDict>>) -> PyResult<toml::Table> {
    params.map_or_else(|| Ok(toml::Table::new()), |d| table(d, 0))
}

/// A dict of `params`, `depth` levels down, as a TOML table.
fn table(dict: &Bound<'_, PyDict>, depth: usize) -> PyResult<toml::Table> {
    let mut table = toml::Table::new();
    for (k, v) in dict.iter() {
        let key: String = k.extract().map_err(|_| {
            let shown = k.repr().map_or_else(|_| "?".into(), |s| s.to_string());
            PyValueError::new_err(format!("params: key {shown} is not a str"))
        })?;
        let value = toml_value(&key, &v, depth)?;
        table.insert(key, value);
    }
    Ok(table)
}

/// A TOML table of env parameters back as a Python dict (of fresh objects).
fn py_dict<'py>(py: Python<'py>, table: &toml::Table) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, v) in table {
        d.set_item(k, py_value(py, v)?)?;
    }
    Ok(d)
}

/// A TOML value of [`toml_value`] back as a Python value.
fn py_value<'py>(py: Python<'py>, v: &toml::Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        toml::Value::String(s) => s.into_pyobject(py)?.into_any(),
        toml::Value::Integer(i) => i.into_pyobject(py)?.into_any(),
        toml::Value::Float(f) => f.into_pyobject(py)?.into_any(),
        toml::Value::Boolean(b) => PyBool::new(py, *b).to_owned().into_any(),
        toml::Value::Datetime(d) => d.to_string().into_pyobject(py)?.into_any(),
        toml::Value::Array(items) => {
            let list = PyList::empty(py);
            for x in items {
                list.append(py_value(py, x)?)?;
            }
            list.into_any()
        }
        toml::Value::Table(t) => py_dict(py, t)?.into_any(),
    })
}

/// `B` environments of one registered task, stepped together with auto-reset.
///
/// # Shapes
/// `reset()` and `step(actions [B, N])` return a dict of numpy arrays: `obs [B, N, O]`,
/// `state [B, S]`, `avail [B, N, A]`, `visible [B, N, N]`, `alive [B, N]` (float32),
/// `reward [B]` and `agent_reward [B, N]` (each agent's own reward, the team reward on a
/// cooperative task; float32), `terminated [B]`, `truncated [B]` (bool), and `final_obs
/// [B, N, O]`, `final_state [B, S]`, `final_alive [B, N]` (float32): the last observation of an
/// episode that ended in this step, before the auto-reset replaced `obs`, `state` and `alive`.
#[pyclass(name = "VecEnv", module = "grdc")]
struct PyVecEnv {
    env: Mutex<Box<dyn VecEnvApi>>,
    /// Actions of the next step, `[B, N]`.
    actions: Mutex<Vec<u32>>,
    /// Stream of `scripted_actions`.
    rng: Mutex<EnvRng>,
    seed: u64,
    /// The `params` the envs were built with (as converted, so later changes to the
    /// caller's dict or its lists do not reach it), for pickling.
    params: Option<toml::Table>,
    /// No `reset`, `step` or `restore` since construction: the envs still hold the
    /// episodes they were built with, which the first `reset` returns.
    fresh: AtomicBool,
}

impl PyVecEnv {
    /// The envs, for one call. A second thread that calls into the same `VecEnv` while a
    /// step runs (without the GIL) gets an error instead of waiting: waiting while holding
    /// the GIL would deadlock with the step, which needs the GIL back to return.
    fn env(&self) -> PyResult<std::sync::MutexGuard<'_, Box<dyn VecEnvApi>>> {
        self.env.try_lock().map_err(|e| match e {
            std::sync::TryLockError::WouldBlock => {
                PyRuntimeError::new_err("this VecEnv is in use by another thread")
            }
            std::sync::TryLockError::Poisoned(_) => {
                PyRuntimeError::new_err("this VecEnv panicked in an earlier call")
            }
        })
    }

    /// The outputs of the last step or reset: copied into the arrays of `out` when given
    /// (found and checked by [`OutArrays::of`] before the envs moved), else as a dict of
    /// fresh numpy arrays.
    fn outputs<'py>(
        &self,
        py: Python<'py>,
        env: &dyn VecEnvApi,
        out: Option<OutArrays<'py>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let o = env.outputs();
        if let Some(out) = out {
            return out.write(&o);
        }
        let d = PyDict::new(py);
        for ((key, shape), src) in float_layout(env).into_iter().zip(float_outputs(&o)) {
            d.set_item(key, PyArray1::from_slice(py, src).reshape(shape.axes())?)?;
        }
        for ((key, shape), src) in flag_layout(env).into_iter().zip(flag_outputs(&o)) {
            d.set_item(key, PyArray1::from_slice(py, src).reshape(shape.axes())?)?;
        }
        Ok(d)
    }
}

/// The arrays of an `out` dict, in the order of [`float_layout`] and [`flag_layout`],
/// borrowed for writing from the check before the step to the copy after it.
struct OutArrays<'py> {
    dict: Bound<'py, PyDict>,
    floats: [PyReadwriteArrayDyn<'py, f32>; 10],
    flags: [PyReadwriteArrayDyn<'py, bool>; 2],
}

impl<'py> OutArrays<'py> {
    /// Find and check every array of `out` before a step changes the envs, so that a bad
    /// `out` leaves them as they were.
    fn of(env: &dyn VecEnvApi, dict: Bound<'py, PyDict>) -> PyResult<Self> {
        let floats =
            all_ok(float_layout(env).map(|(key, shape)| out_array(&dict, key, shape.axes())))?;
        let flags =
            all_ok(flag_layout(env).map(|(key, shape)| out_array(&dict, key, shape.axes())))?;
        Ok(Self { dict, floats, flags })
    }

    /// Copy `o` into the arrays; returns the dict.
    fn write(mut self, o: &Outputs<'_>) -> PyResult<Bound<'py, PyDict>> {
        fn copy<T: numpy::Element + Copy>(
            dst: &mut PyReadwriteArrayDyn<'_, T>,
            src: &[T],
        ) -> PyResult<()> {
            let slice = dst.as_slice_mut().map_err(|e| PyValueError::new_err(e.to_string()))?;
            slice.copy_from_slice(src);
            Ok(())
        }
        for (dst, src) in self.floats.iter_mut().zip(float_outputs(o)) {
            copy(dst, src)?;
        }
        for (dst, src) in self.flags.iter_mut().zip(flag_outputs(o)) {
            copy(dst, src)?;
        }
        Ok(self.dict)
    }
}

/// The values of `items`, or the first error among them (no allocation, unlike a `collect`).
fn all_ok<T, const K: usize>(items: [PyResult<T>; K]) -> PyResult<[T; K]> {
    if let Some(first) = items.iter().position(Result::is_err) {
        let err = items.into_iter().nth(first).and_then(Result::err);
        return Err(err.expect("an error at the position found"));
    }
    Ok(items.map(|r| r.unwrap_or_else(|_| unreachable!("no error among the items"))))
}

/// An output's shape (at most three axes), without an allocation per step.
#[derive(Clone, Copy)]
struct Shape {
    dims: [usize; 3],
    ndim: usize,
}

impl Shape {
    fn of(axes: &[usize]) -> Self {
        let mut dims = [0; 3];
        dims[..axes.len()].copy_from_slice(axes);
        Self { dims, ndim: axes.len() }
    }

    fn axes(&self) -> &[usize] {
        &self.dims[..self.ndim]
    }
}

/// Names and shapes of the float32 outputs, in the order of [`float_outputs`].
fn float_layout(env: &dyn VecEnvApi) -> [(&'static str, Shape); 10] {
    let s = env.spec();
    let (b, n) = (env.num_envs(), s.n_agents);
    [
        ("obs", Shape::of(&[b, n, s.obs_dim])),
        ("state", Shape::of(&[b, s.state_dim])),
        ("avail", Shape::of(&[b, n, s.n_actions])),
        ("visible", Shape::of(&[b, n, n])),
        ("alive", Shape::of(&[b, n])),
        ("reward", Shape::of(&[b])),
        ("agent_reward", Shape::of(&[b, n])),
        ("final_obs", Shape::of(&[b, n, s.obs_dim])),
        ("final_state", Shape::of(&[b, s.state_dim])),
        ("final_alive", Shape::of(&[b, n])),
    ]
}

fn float_outputs<'a>(o: &Outputs<'a>) -> [&'a [f32]; 10] {
    [
        o.obs,
        o.state,
        o.avail,
        o.visible,
        o.alive,
        o.reward,
        o.agent_reward,
        o.final_obs,
        o.final_state,
        o.final_alive,
    ]
}

/// Names and shapes of the bool outputs, in the order of [`flag_outputs`].
fn flag_layout(env: &dyn VecEnvApi) -> [(&'static str, Shape); 2] {
    let b = env.num_envs();
    [("terminated", Shape::of(&[b])), ("truncated", Shape::of(&[b]))]
}

fn flag_outputs<'a>(o: &Outputs<'a>) -> [&'a [bool]; 2] {
    [o.terminated, o.truncated]
}

/// The array `out[key]`, checked: the dtype of `T`, the shape `shape`, C-contiguous and
/// writeable.
fn out_array<'py, T: numpy::Element>(
    out: &Bound<'py, PyDict>,
    key: &str,
    shape: &[usize],
) -> PyResult<PyReadwriteArrayDyn<'py, T>> {
    let bad = |what: String| PyValueError::new_err(format!("out[{key:?}]: {what}"));
    let item = out.get_item(key)?.ok_or_else(|| bad("missing".into()))?;
    let array = item
        .cast_into::<PyArrayDyn<T>>()
        .map_err(|_| bad(format!("not a numpy array of {}", std::any::type_name::<T>())))?;
    if array.shape() != shape {
        return Err(bad(format!("shape {:?}, expected {shape:?}", array.shape())));
    }
    if !array.is_c_contiguous() {
        return Err(bad("not C-contiguous".into()));
    }
    if !array.is_aligned() {
        // Caught here, before the step, not when the outputs are copied after it.
        return Err(bad("misaligned (a view at an odd byte offset); np.zeros makes one".into()));
    }
    // A read-only array (or one borrowed elsewhere, e.g. given twice) is refused here,
    // before any step.
    array.try_readwrite().map_err(|e| match e {
        BorrowError::NotWriteable => bad("not writeable".into()),
        _ => bad("shares memory with another array of `out`".into()),
    })
}

/// `actions` (an integer numpy array `[B, N]`) copied into `out`, each checked `≥ 0`.
fn copy_actions(actions: &Bound<'_, PyAny>, b: usize, n: usize, out: &mut [u32]) -> PyResult<()> {
    let shape_error = |got: &[usize]| {
        PyValueError::new_err(format!("actions: shape {got:?}, expected [{b}, {n}]"))
    };
    macro_rules! copy_from {
        ($t:ty) => {
            if let Ok(a) = actions.extract::<PyReadonlyArray2<'_, $t>>() {
                if a.shape() != [b, n] {
                    return Err(shape_error(a.shape()));
                }
                if !a.is_aligned() {
                    return Err(PyValueError::new_err(
                        "actions: a misaligned array (a view at an odd byte offset or a \
                         structured-array field); np.ascontiguousarray(actions) copies it",
                    ));
                }
                let a = a.as_array();
                for (slot, (&v, idx)) in out.iter_mut().zip(a.iter().zip(0..)) {
                    *slot = u32::try_from(v).map_err(|_| {
                        PyValueError::new_err(format!(
                            "actions[{}, {}] = {v} is not an action index",
                            idx / n,
                            idx % n
                        ))
                    })?;
                }
                return Ok(());
            }
        };
    }
    copy_from!(i64);
    copy_from!(i32);
    copy_from!(i16);
    copy_from!(i8);
    copy_from!(u64);
    copy_from!(u32);
    copy_from!(u16);
    copy_from!(u8);
    // What was passed instead: an array's dtype and shape, else the type.
    let got = match (actions.getattr("dtype"), actions.getattr("shape")) {
        (Ok(dtype), Ok(shape)) => {
            format!("an array of dtype {} and shape {}", dtype.str()?, shape.str()?)
        }
        _ => actions.get_type().name()?.to_string(),
    };
    Err(PyValueError::new_err(format!(
        "actions: an integer numpy array of shape [{b}, {n}] expected, got {got}"
    )))
}

#[pymethods]
impl PyVecEnv {
    /// `VecEnv(name, num_envs=1, seed=0, params=None)`: `num_envs` copies of the registered
    /// env `name` (`grdc.envs()` lists them) with its preset parameters and `params`
    /// overriding them; raises `ValueError` naming an unknown env, key or value.
    #[new]
    #[pyo3(signature = (name, num_envs = 1, seed = 0, params = None))]
    fn new(
        name: &str,
        num_envs: usize,
        seed: u64,
        params: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let table = overrides(params)?;
        let env =
            grdc_envs::make(name, &table, num_envs, seed, rng::domain::ENV).map_err(value_error)?;
        let n = env.spec().n_agents;
        Ok(Self {
            env: Mutex::new(env),
            actions: Mutex::new(vec![0; num_envs * n]),
            rng: Mutex::new(rng::stream(seed, rng::domain::ACTION, 0)),
            seed,
            params: params.map(|_| table),
            fresh: AtomicBool::new(true),
        })
    }

    /// Pickling (`pickle`, `copy.deepcopy`, `multiprocessing`, SuperSuit's vector envs): the
    /// copy is built from the same constructor arguments and restored to this one's
    /// `snapshot`, with the stream of `scripted_actions` and whether the first `reset` is still
    /// to come, so both continue identically.
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyTuple>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let this = slf.borrow();
        let env = this.env()?;
        let params = this.params.as_ref().map(|t| py_dict(py, t)).transpose()?;
        let args =
            (env.spec().name.clone(), env.num_envs(), this.seed, params).into_pyobject(py)?;
        let snapshot = PyBytes::new(py, &env.snapshot().map_err(value_error)?);
        let rng = this.rng.lock().map_err(|_| PyRuntimeError::new_err("poisoned"))?;
        let rng = serde_json::to_vec(&*rng).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        let fresh = this.fresh.load(Ordering::SeqCst);
        let state = (snapshot, fresh, PyBytes::new(py, &rng)).into_pyobject(py)?;
        Ok((slf.get_type().into_any(), args, state))
    }

    /// The other half of `__reduce__`.
    fn __setstate__(&self, state: (Vec<u8>, bool, Vec<u8>)) -> PyResult<()> {
        let (snapshot, fresh, rng) = state;
        self.env()?.restore(&snapshot).map_err(value_error)?;
        let rng: EnvRng = serde_json::from_slice(&rng)
            .map_err(|e| PyValueError::new_err(format!("pickled scripted-action stream: {e}")))?;
        *self.rng.lock().map_err(|_| PyRuntimeError::new_err("poisoned"))? = rng;
        self.fresh.store(fresh, Ordering::SeqCst);
        Ok(())
    }

    /// Start new episodes in every env; returns the outputs (written into `out`, a dict
    /// returned by an earlier `reset` or `step`, when given). The first `reset` of a new
    /// `VecEnv` returns the episodes it was built with, the first ones `grdc train` plays
    /// for the same seed; every later one draws new episodes.
    #[pyo3(signature = (out = None))]
    fn reset<'py>(
        &self,
        py: Python<'py>,
        out: Option<Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let mut env = self.env()?;
        let out = out.map(|d| OutArrays::of(env.as_ref(), d)).transpose()?;
        if !self.fresh.swap(false, Ordering::SeqCst) {
            env.reset_all();
        }
        self.outputs(py, env.as_ref(), out)
    }

    /// Apply the joint actions `[B, N]` (integers; every action must be available) and
    /// auto-reset the envs whose episode ended; returns the outputs. With `out` (a dict
    /// returned by an earlier `reset` or `step`), they are copied into its arrays instead of
    /// new ones: `out = env.step(actions, out)` allocates nothing. Raises `ValueError` for
    /// a wrong shape or an unavailable action (the env is then unchanged).
    #[pyo3(signature = (actions, out = None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        out: Option<Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let mut env = self.env()?;
        let mut buf = self.actions.lock().map_err(|_| PyRuntimeError::new_err("poisoned"))?;
        copy_actions(actions, env.num_envs(), env.spec().n_agents, &mut buf)?;
        let out = out.map(|d| OutArrays::of(env.as_ref(), d)).transpose()?;
        let stepped = {
            let env: &mut dyn VecEnvApi = env.as_mut();
            let buf: &[u32] = &buf;
            py.detach(|| env.step(buf))
        };
        stepped.map_err(value_error)?;
        self.fresh.store(false, Ordering::SeqCst);
        self.outputs(py, env.as_ref(), out)
    }

    /// The episodes that ended in the last step: dicts with `env_index`, `episode_return`,
    /// `length`, `won`, `truncated` and `stats` (a dict of the env's statistics, keyed by
    /// `stat_names`: for SMAC tasks `won`, `draw`, `lost`, `allies_alive`, …).
    fn finished<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let env = self.env()?;
        let names = &env.spec().stat_names;
        let stats = env.finished_stats();
        let out = PyList::empty(py);
        for (k, e) in env.finished().iter().enumerate() {
            let d = PyDict::new(py);
            d.set_item("env_index", e.env_index)?;
            d.set_item("episode_return", e.episode_return)?;
            d.set_item("length", e.length)?;
            d.set_item("won", e.won)?;
            d.set_item("truncated", e.truncated)?;
            let st = PyDict::new(py);
            for (j, name) in names.iter().enumerate() {
                st.set_item(*name, stats[k * names.len() + j])?;
            }
            d.set_item("stats", st)?;
            out.append(d)?;
        }
        Ok(out)
    }

    /// Actions `[B, N]` (int64) of a reference policy for the current states: `random`
    /// (uniform over the available actions) or one of `scripted_policies`. Draws come from
    /// a stream of the env's seed.
    #[pyo3(signature = (policy = "random"))]
    fn scripted_actions<'py>(&self, py: Python<'py>, policy: &str) -> PyResult<Bound<'py, PyAny>> {
        let env = self.env()?;
        let (b, n) = (env.num_envs(), env.spec().n_agents);
        let mut out = vec![0u32; b * n];
        let mut rng = self.rng.lock().map_err(|_| PyRuntimeError::new_err("poisoned"))?;
        env.scripted_actions(policy, &mut rng, &mut out).map_err(value_error)?;
        let wide: Vec<i64> = out.into_iter().map(i64::from).collect();
        Ok(PyArray1::from_vec(py, wide).reshape([b, n])?.into_any())
    }

    /// The JSON replay frame of env `index` (positions, health, orders, combat events), as
    /// text (`json.loads` it); the frames `grdc replay` draws.
    fn replay_frame(&self, index: usize) -> PyResult<String> {
        let env = self.env()?;
        if index >= env.num_envs() {
            return Err(PyValueError::new_err(format!(
                "index {index} is out of range for {} envs",
                env.num_envs()
            )));
        }
        Ok(env.replay_frame(index).to_string())
    }

    /// The current outputs, as `reset` and `step` return them (after `restore`, those of
    /// the restored envs), written into `out` when given.
    #[pyo3(name = "outputs", signature = (out = None))]
    fn current_outputs<'py>(
        &self,
        py: Python<'py>,
        out: Option<Bound<'py, PyDict>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let env = self.env()?;
        let out = out.map(|d| OutArrays::of(env.as_ref(), d)).transpose()?;
        self.outputs(py, env.as_ref(), out)
    }

    /// The complete state of the envs (their states and RNG streams, counters) as bytes,
    /// for `restore`; not the stream of `scripted_actions`, which goes on where it is.
    fn snapshot<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let bytes = self.env()?.snapshot().map_err(value_error)?;
        Ok(PyBytes::new(py, &bytes))
    }

    /// Restore a `snapshot` of an identically configured `VecEnv`.
    fn restore(&self, bytes: &[u8]) -> PyResult<()> {
        self.env()?.restore(bytes).map_err(value_error)?;
        self.fresh.store(false, Ordering::SeqCst);
        Ok(())
    }

    /// Registered env name.
    #[getter]
    fn name(&self) -> PyResult<String> {
        Ok(self.env()?.spec().name.clone())
    }
    /// Number of envs `B`.
    #[getter]
    fn num_envs(&self) -> PyResult<usize> {
        Ok(self.env()?.num_envs())
    }
    /// Agents per env `N`.
    #[getter]
    fn n_agents(&self) -> PyResult<usize> {
        Ok(self.env()?.spec().n_agents)
    }
    /// Actions per agent `A`.
    #[getter]
    fn n_actions(&self) -> PyResult<usize> {
        Ok(self.env()?.spec().n_actions)
    }
    /// Observation size `O`.
    #[getter]
    fn obs_dim(&self) -> PyResult<usize> {
        Ok(self.env()?.spec().obs_dim)
    }
    /// Global state size `S`.
    #[getter]
    fn state_dim(&self) -> PyResult<usize> {
        Ok(self.env()?.spec().state_dim)
    }
    /// Time limit in steps.
    #[getter]
    fn episode_limit(&self) -> PyResult<usize> {
        Ok(self.env()?.spec().episode_limit)
    }
    /// Whether the task has a win condition (combat tasks).
    #[getter]
    fn has_win(&self) -> PyResult<bool> {
        Ok(self.env()?.spec().has_win)
    }
    /// Names of the per-episode statistics in `finished()`.
    #[getter]
    fn stat_names(&self) -> PyResult<Vec<&'static str>> {
        Ok(self.env()?.spec().stat_names.clone())
    }
    /// Names of the scripted reference policies besides `random`.
    #[getter]
    fn scripted_policies(&self) -> PyResult<Vec<&'static str>> {
        Ok(self.env()?.scripted_policies().to_vec())
    }
    /// The master seed.
    #[getter]
    fn seed(&self) -> u64 {
        self.seed
    }

    fn __repr__(&self) -> PyResult<String> {
        let env = self.env()?;
        let s = env.spec();
        Ok(format!(
            "VecEnv({:?}, num_envs={}, seed={}): N={} agents, A={} actions, O={}, S={}",
            s.name,
            env.num_envs(),
            self.seed,
            s.n_agents,
            s.n_actions,
            s.obs_dim,
            s.state_dim
        ))
    }
}

/// The registered envs as `(name, family, description)` tuples.
#[pyfunction]
fn envs() -> Vec<(&'static str, &'static str, &'static str)> {
    grdc_envs::registered().into_iter().map(|e| (e.name, e.family, e.description)).collect()
}

/// The compiled part of the `grdc` package.
#[pymodule]
fn _grdc(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyVecEnv>()?;
    m.add_function(wrap_pyfunction!(envs, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
