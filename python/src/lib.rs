//! `kestrel._kestrel`: the native half of Kestrel's Python package (`python/kestrel`). It runs a
//! controller generation's whole protocol in Rust — the runtime's controller endpoint
//! (`runtime::pipeline::run_fallible_controller_process`: flags, setup file, placement and
//! priority, ready, warm-up, lead and follow, retirement, the final report) — and calls Python
//! only for the law:
//!
//! - [`fly_law`]: Kestrel's controller pipeline (reference, outer loop, command filters, mixer,
//!   clamp, the handoff state) around a law object with `vertical_feedback(z)`, `wrench(law)`
//!   and optionally `follow(applied)`: the `controller::ControlLaw` contract, in Python;
//! - [`fly_step`]: the whole step in Python, `step(tick)` returning the four thrusts, with the
//!   reference and the mixer at hand on the tick.
//!
//! Why a native module over the runtime rather than Python over the iceoryx2 binding is
//! docs/architecture.md §10's "A controller in Python": one implementation of the protocol and
//! of the pipeline, so that a Python PD is bit for bit Kestrel's PD, and the per-tick protocol
//! work costs what it costs a Rust controller.
//!
//! A Python exception in the law is a controller death: the process ends with
//! `runtime::pipeline::STEP_FAILED`, its traceback on stderr and its last lines in the `failed`
//! line, which the supervisor puts in the flight's report.

use std::cell::RefCell;

use controller::wire::{CommandMessage, Estimate, Sensors};
use controller::{ChannelError, ControlLaw, Controller, ControllerConfig, ControllerSetup, LawInput, ReferenceSample, Trajectory};
use pyo3::prelude::*;
use pyo3::types::{PyString, PyTuple};
use pyo3::{intern, IntoPyObjectExt};
use runtime::pipeline::{run_fallible_controller_process, ControllerInput, StepFailed};
use vehicle::{clamp_thrusts, mix, NominalModel, State, Wrench};

/// How many of a traceback's last lines go to the report (all of it goes to stderr).
const TRACEBACK_LINES_REPORTED: usize = 8;

/// Ticks of the rehearsal before the process joins the flight ([`rehearsal_copy`]).
const REHEARSAL_TICKS: u64 = 50;

/// One channel's tracking error (`controller::ChannelError`): e = r - y, edot = rdot - ydot,
/// and the reference's second derivative.
#[pyclass(frozen, get_all, module = "kestrel", name = "ChannelError")]
#[derive(Clone, Copy)]
struct PyChannelError {
    error: f64,
    error_rate: f64,
    reference_acceleration: f64,
}

impl From<&ChannelError> for PyChannelError {
    fn from(e: &ChannelError) -> Self {
        Self { error: e.error, error_rate: e.error_rate, reference_acceleration: e.reference_acceleration }
    }
}

/// The measured state (docs/model.md §1): position and velocity in the world frame, m and m/s;
/// attitude (phi, theta, psi) and its rates, rad and rad/s.
#[pyclass(frozen, module = "kestrel", name = "State")]
#[derive(Clone, Copy)]
struct PyState {
    array: [f64; 12],
}

#[pymethods]
impl PyState {
    /// x, y, z, m.
    #[getter]
    fn position(&self) -> (f64, f64, f64) {
        (self.array[0], self.array[1], self.array[2])
    }
    /// vx, vy, vz, m/s.
    #[getter]
    fn velocity(&self) -> (f64, f64, f64) {
        (self.array[3], self.array[4], self.array[5])
    }
    /// phi, theta, psi, rad.
    #[getter]
    fn attitude(&self) -> (f64, f64, f64) {
        (self.array[6], self.array[7], self.array[8])
    }
    /// phidot, thetadot, psidot, rad/s.
    #[getter]
    fn attitude_rate(&self) -> (f64, f64, f64) {
        (self.array[9], self.array[10], self.array[11])
    }
    /// All twelve, in the wire's order (x, y, z, vx, vy, vz, phi, theta, psi, phidot, thetadot,
    /// psidot): `numpy.asarray(state.array())` for a vector.
    fn array(&self) -> [f64; 12] {
        self.array
    }
}

/// What a law sees at a tick (`controller::LawInput`).
#[pyclass(frozen, module = "kestrel", name = "LawInput")]
struct PyLawInput {
    errors: [PyChannelError; 4],
    disturbance_estimate: [f64; 4],
    measured: PyState,
    model: NominalModel,
}

#[pymethods]
impl PyLawInput {
    /// The tracking errors of z, phi, theta, psi (`ChannelError`s).
    #[getter]
    fn errors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyTuple>> {
        PyTuple::new(py, self.errors)
    }
    /// d_hat of z (m/s^2), phi, theta, psi (rad/s^2), the observer's estimate at this tick.
    #[getter]
    fn disturbance_estimate(&self) -> [f64; 4] {
        self.disturbance_estimate
    }
    /// The measured state.
    #[getter]
    fn measured(&self) -> PyState {
        self.measured
    }
    /// The wrench (U1, U2, U3, U4) that gives each channel its desired acceleration on the
    /// nominal model, u = (a - f) / b (docs/model.md §12): how Kestrel's laws end.
    fn wrench_for(&self, accelerations: [f64; 4]) -> [f64; 4] {
        let measured = State::from_array(&self.measured.array);
        let input =
            LawInput { errors: [ChannelError::default(); 4], disturbance_estimate: [0.0; 4], measured: &measured, model: &self.model };
        wrench_array(&input.wrench_for(accelerations))
    }
}

fn wrench_array(w: &Wrench) -> [f64; 4] {
    [w.thrust, w.roll_torque, w.pitch_torque, w.yaw_torque]
}

/// A control law written in Python, as Kestrel's controller carries it. The trait's methods
/// cannot fail, so the first exception is kept and the step that raised it is failed after
/// the controller's step returns (its command is never published).
struct PythonLaw {
    object: Py<PyAny>,
    follows: bool,
    /// The object has `retune(gains)`.
    retunes: bool,
    model: NominalModel,
    failure: RefCell<Option<PyErr>>,
}

impl PythonLaw {
    fn failed(&self, error: PyErr) -> f64 {
        self.failure.borrow_mut().get_or_insert(error);
        f64::NAN
    }
}

impl ControlLaw for PythonLaw {
    fn vertical_feedback(&self, z: &ChannelError) -> f64 {
        Python::attach(|py| self.object.call_method1(py, intern!(py, "vertical_feedback"), (PyChannelError::from(z),))?.extract::<f64>(py))
            .unwrap_or_else(|e| self.failed(e))
    }

    fn wrench(&mut self, input: &LawInput) -> Wrench {
        let argument = PyLawInput {
            errors: input.errors.each_ref().map(PyChannelError::from),
            disturbance_estimate: input.disturbance_estimate,
            measured: PyState { array: input.measured.to_array() },
            model: self.model,
        };
        let wrench = Python::attach(|py| self.object.call_method1(py, intern!(py, "wrench"), (argument,))?.extract::<[f64; 4]>(py));
        match wrench {
            Ok([thrust, roll_torque, pitch_torque, yaw_torque]) => Wrench { thrust, roll_torque, pitch_torque, yaw_torque },
            Err(e) => {
                let nan = self.failed(e);
                Wrench { thrust: nan, roll_torque: nan, pitch_torque: nan, yaw_torque: nan }
            }
        }
    }

    fn follow(&mut self, applied: &Wrench) {
        if !self.follows {
            return;
        }
        let result = Python::attach(|py| self.object.call_method1(py, intern!(py, "follow"), (wrench_array(applied),)).map(drop));
        if let Err(e) = result {
            self.failed(e);
        }
    }

    fn retune(&mut self, gains: &ControllerConfig) {
        if !self.retunes {
            return;
        }
        if let Err(e) = Python::attach(|py| retune(py, &self.object, gains)) {
            self.failed(e);
        }
    }
}

/// The flight's gains changed (`kestrel set`, before this tick's step): the law's or step's
/// `retune(gains)` is called with the `[controller]` section as it now stands, a dict of the
/// shape of `Setup.gains` (its law tables under `gains["laws"]`).
fn retune(py: Python<'_>, object: &Py<PyAny>, gains: &ControllerConfig) -> PyResult<()> {
    let text = serde_json::to_string(gains).map_err(|e| pyo3::exceptions::PyValueError::new_err(e.to_string()))?;
    let gains = py.import(intern!(py, "json"))?.call_method1(intern!(py, "loads"), (text,))?;
    object.call_method1(py, intern!(py, "retune"), (gains,)).map(drop)
}

/// A deep copy of the law or step object (`copy.deepcopy`) to rehearse on before the process
/// joins the flight: a Python function's first calls are slow (its code specialised by the
/// interpreter, attributes looked up, the module's classes made on first use; measured: the
/// first tick of a Python PD took 670 µs, a miss, where the others take about 4), and the warm-up
/// rounds do not step the law. The copy is stepped [`REHEARSAL_TICKS`] times and dropped, so
/// that the law flown keeps its own state untouched; its code objects, which the copy shares,
/// are warm. None when the object cannot be copied: it then flies cold.
fn rehearsal_copy(py: Python<'_>, object: &Py<PyAny>) -> Option<Py<PyAny>> {
    let copy = py.import("copy").ok()?;
    copy.call_method1("deepcopy", (object,)).ok().map(Bound::unbind)
}

/// An exception as its traceback: all of it, and its last lines.
fn traceback(py: Python<'_>, error: &PyErr) -> (String, String) {
    let formatted = (|| -> PyResult<String> {
        let lines = py.import("traceback")?.call_method1("format_exception", (error.get_type(py), error.value(py), error.traceback(py)))?;
        PyString::new(py, "").call_method1("join", (lines,))?.extract()
    })();
    let whole = formatted.unwrap_or_else(|_| error.to_string());
    let lines: Vec<&str> = whole.trim_end().lines().collect();
    let last = lines[lines.len().saturating_sub(TRACEBACK_LINES_REPORTED)..].join("\n");
    (whole, last)
}

/// An exception that ends the process: the whole traceback on stderr, its last lines returned.
fn ended_by(py: Python<'_>, program: &str, error: &PyErr) -> String {
    let (whole, last) = traceback(py, error);
    eprintln!("{program}: a Python exception ended the controller:\n{whole}");
    last
}

/// The setup file the supervisor handed this generation, read by Kestrel, and the law built from
/// it by `build(setup_json, own_arguments)`.
fn build_with(
    py: Python<'_>,
    program: &str,
    build: &Py<PyAny>,
    args: &runtime::role::RoleArgs,
    own: &[String],
) -> Result<(ControllerSetup, Py<PyAny>), Box<dyn std::error::Error>> {
    let setup = ControllerSetup::from_file(&args.config)?;
    let json = serde_json::to_string(&setup)?;
    match build.call1(py, (json, own.to_vec())) {
        Ok(object) => Ok((setup, object)),
        Err(error) => Err(format!("building the controller raised:\n{}", ended_by(py, program, &error)).into()),
    }
}

/// Fly the law `build(setup_json, own_arguments)` returns, inside Kestrel's controller pipeline,
/// as one controller generation of the flight the protocol flags in `arguments` name. Returns the
/// process's exit code: 0 at the flight's end, 2 if it could not start or lost its ports,
/// `STEP_FAILED` (3) if the law raised. The interpreter stays attached for the whole flight:
/// other Python threads do not run while it flies.
#[pyfunction]
fn fly_law(py: Python<'_>, program: String, arguments: Vec<String>, build: Py<PyAny>) -> u8 {
    let build_law = |args: &runtime::role::RoleArgs, own: &[String]| {
        let (setup, object) = build_with(py, &program, &build, args, own)?;
        let follows = object.bind(py).hasattr(intern!(py, "follow"))?;
        let retunes = object.bind(py).hasattr(intern!(py, "retune"))?;
        let law = |object| PythonLaw { object, follows, retunes, model: setup.nominal, failure: RefCell::new(None) };
        if let Some(copy) = rehearsal_copy(py, &object) {
            // The whole pipeline on a vehicle at rest, leading and then following; a failure
            // here is not the flight's (the flight will show it if it is real).
            let mut rehearsal = setup.controller_of(law(copy));
            for tick in 0..REHEARSAL_TICKS {
                let following = tick >= REHEARSAL_TICKS / 2;
                rehearsal.answer(tick, following, tick as f64 * setup.dt, &Sensors::default(), &[0.0; 4]);
                if rehearsal.law().failure.take().is_some() {
                    break;
                }
            }
        }
        Ok(setup.controller_of(law(object)))
    };
    let step = |controller: &mut Controller<PythonLaw>, input: &ControllerInput<Sensors, Estimate>| {
        controller.retune(input.parameters.changed, &input.parameters.values);
        let command =
            controller.answer(input.header.tick, input.following, input.header.sim_time, &input.sensors, &input.estimate.disturbance);
        match controller.law().failure.take() {
            None => Ok(command),
            Some(error) => Err(StepFailed(ended_by(py, &program, &error))),
        }
    };
    run_fallible_controller_process(&program, arguments, build_law, step)
}

/// The reference at a tick (`controller::ReferenceSample`).
#[pyclass(frozen, module = "kestrel", name = "Reference")]
#[derive(Clone, Copy)]
struct PyReference {
    sample: ReferenceSample,
}

#[pymethods]
impl PyReference {
    /// x_d, y_d, z_d, m.
    #[getter]
    fn position(&self) -> [f64; 3] {
        self.sample.position.map(|s| s.value)
    }
    /// Their rates, m/s.
    #[getter]
    fn velocity(&self) -> [f64; 3] {
        self.sample.position.map(|s| s.rate)
    }
    /// Their second derivatives, m/s^2.
    #[getter]
    fn acceleration(&self) -> [f64; 3] {
        self.sample.position.map(|s| s.acceleration)
    }
    /// psi_d, its rate and second derivative (rad, rad/s, rad/s^2).
    #[getter]
    fn yaw(&self) -> (f64, f64, f64) {
        (self.sample.yaw.value, self.sample.yaw.rate, self.sample.yaw.acceleration)
    }
}

/// What a whole step written in Python sees at tick k.
#[pyclass(frozen, module = "kestrel", name = "Tick")]
struct PyTick {
    #[pyo3(get)]
    tick: u64,
    /// The simulated time, s.
    #[pyo3(get)]
    time: f64,
    /// Whether this controller follows another (a shadow or a standby) at this tick.
    #[pyo3(get)]
    following: bool,
    sensors: Sensors,
    disturbance_estimate: [f64; 4],
    reference: ReferenceSample,
    model: NominalModel,
}

#[pymethods]
impl PyTick {
    /// The measured state.
    #[getter]
    fn measured(&self) -> PyState {
        PyState { array: self.sensors.measured }
    }
    /// T1..T4 the plant applied over the previous step, N.
    #[getter]
    fn applied_thrusts(&self) -> [f64; 4] {
        self.sensors.applied_thrusts
    }
    /// d_hat of z, phi, theta, psi at this tick.
    #[getter]
    fn disturbance_estimate(&self) -> [f64; 4] {
        self.disturbance_estimate
    }
    /// Kestrel's reference at this tick.
    #[getter]
    fn reference(&self) -> PyReference {
        PyReference { sample: self.reference }
    }
    /// The rotor thrusts T1..T4 of a wrench (U1..U4) by Kestrel's mixer, clamped to
    /// [0, T_max] as Kestrel's controller clamps them (docs/model.md §14).
    fn thrusts_for(&self, wrench: [f64; 4]) -> [f64; 4] {
        let [thrust, roll_torque, pitch_torque, yaw_torque] = wrench;
        let params = &self.model.params;
        clamp_thrusts(&mix(&Wrench { thrust, roll_torque, pitch_torque, yaw_torque }, params), params.thrust_max).0
    }
}

/// A whole step in Python, and the reference its commands are scored against.
struct PythonStep {
    object: Py<PyAny>,
    /// The object has `retune(gains)`.
    retunes: bool,
    trajectory: Trajectory,
    /// The `[controller]` section as changed in flight: its reference offset moves the
    /// reference handed to the step.
    gains: controller::ControllerConfig,
    model: NominalModel,
}

/// Fly `build(setup_json, own_arguments).step(tick)` as one controller generation: it returns
/// the four thrusts T1..T4 (N) of each tick, which are clamped to [0, T_max]; the command carries
/// Kestrel's reference at the tick (which the monitor scores against) and hands on the shared
/// state it was given (a successor adopts the command filters the flight had). Exit codes as
/// [`fly_law`]'s.
#[pyfunction]
fn fly_step(py: Python<'_>, program: String, arguments: Vec<String>, build: Py<PyAny>) -> u8 {
    let build_step = |args: &runtime::role::RoleArgs, own: &[String]| {
        let (setup, object) = build_with(py, &program, &build, args, own)?;
        if !object.bind(py).hasattr(intern!(py, "step"))? {
            return Err("the controller has no step(tick) method".into());
        }
        let trajectory = setup.reference.trajectory();
        if let Some(copy) = rehearsal_copy(py, &object) {
            // As fly_law rehearses: the copy stepped on a vehicle at rest, then dropped.
            for tick in 0..REHEARSAL_TICKS {
                let time = tick as f64 * setup.dt;
                let rehearsed = PyTick {
                    tick,
                    time,
                    following: tick >= REHEARSAL_TICKS / 2,
                    sensors: Sensors::default(),
                    disturbance_estimate: [0.0; 4],
                    reference: trajectory.sample(time),
                    model: setup.nominal,
                };
                if copy.call_method1(py, intern!(py, "step"), (rehearsed,)).and_then(|t| t.extract::<[f64; 4]>(py)).is_err() {
                    break;
                }
            }
        }
        let retunes = object.bind(py).hasattr(intern!(py, "retune"))?;
        Ok(PythonStep { object, retunes, trajectory, gains: setup.gains.clone(), model: setup.nominal })
    };
    let step = |state: &mut PythonStep, input: &ControllerInput<Sensors, Estimate>| {
        state.gains.retune(input.parameters.changed, &input.parameters.values);
        if input.parameters.changed != 0 && state.retunes {
            retune(py, &state.object, &state.gains).map_err(|error| StepFailed(ended_by(py, &program, &error)))?;
        }
        let reference = state.gains.reference_offset.applied_to(state.trajectory.sample(input.header.sim_time));
        let tick = PyTick {
            tick: input.header.tick,
            time: input.header.sim_time,
            following: input.following,
            sensors: input.sensors,
            disturbance_estimate: input.estimate.disturbance,
            reference,
            model: state.model,
        };
        let thrusts = tick
            .into_py_any(py)
            .and_then(|tick| state.object.call_method1(py, intern!(py, "step"), (tick,))?.extract::<[f64; 4]>(py))
            .map_err(|error| StepFailed(ended_by(py, &program, &error)))?;
        let (thrusts, saturated) = clamp_thrusts(&thrusts, state.model.params.thrust_max);
        let [x, y, z] = reference.position.map(|s| s.value);
        Ok(CommandMessage {
            thrusts,
            saturated: u64::from(saturated),
            position_reference: [x, y, z],
            yaw_reference: reference.yaw.value,
            attitude_reference: [0.0; 2],
            filter_state: input.sensors.applied_filter_state,
        })
    };
    run_fallible_controller_process(&program, arguments, build_step, step)
}

/// The module `kestrel._kestrel`; `kestrel` (python/kestrel/__init__.py) is its public face.
#[pymodule]
fn _kestrel(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_class::<PyChannelError>()?;
    module.add_class::<PyState>()?;
    module.add_class::<PyLawInput>()?;
    module.add_class::<PyReference>()?;
    module.add_class::<PyTick>()?;
    module.add_function(wrap_pyfunction!(fly_law, module)?)?;
    module.add_function(wrap_pyfunction!(fly_step, module)?)?;
    module.add("STEP_FAILED", runtime::pipeline::STEP_FAILED)?;
    Ok(())
}
