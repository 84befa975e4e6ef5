//! kpde from Python: the library's one run path (`kpde::run::Run`) behind a small API of
//! numpy arrays and dicts. Nothing here solves or decides: it converts arguments into the
//! overrides and settings the command line would build, runs, and converts the results.

use kpde::problem::load::{load_str, Overrides};
use kpde::run::{Cancel, Progress, Run, RunError, Settings};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

pyo3::create_exception!(
    kpde,
    InputError,
    PyValueError,
    "Bad input: the message names the file, the key, the value and what was expected (the command line's exit code 2)."
);
pyo3::create_exception!(kpde, SolveError, PyRuntimeError, "A failed solve (blow-up, a guard set to stop); `.summary` holds what is known of the run (the command line's exit code 3).");

/// A problem: the text of a `.kpde` file (and where it came from).
#[pyclass(module = "kpde", frozen)]
struct Problem {
    text: String,
    file: String,
    path: Option<PathBuf>,
}

fn input_error(e: impl std::fmt::Display) -> PyErr {
    InputError::new_err(e.to_string())
}

impl Problem {
    fn new(text: String, file: String, path: Option<PathBuf>) -> PyResult<Problem> {
        // Loaded once here so that bad input is reported at once, with the CLI's message.
        load_str(&text, &file, &Overrides::default()).map_err(input_error)?;
        Ok(Problem { text, file, path })
    }
}

/// A number or string keyword as the command line's text (floats by their shortest
/// round-trip repr, so nothing is rounded).
fn option_text(v: &Bound<'_, PyAny>, key: &str) -> PyResult<String> {
    if v.is_instance_of::<PyBool>() {
        return Err(PyTypeError::new_err(format!(
            "{key}: expected a number or a string, not a bool"
        )));
    }
    if v.is_instance_of::<PyString>() || v.is_instance_of::<PyInt>() || v.is_instance_of::<PyFloat>() {
        return Ok(v.str()?.to_string());
    }
    Err(PyTypeError::new_err(format!(
        "{key}: expected a number or a string, got {}",
        v.get_type().name()?
    )))
}

/// A Python value as TOML (for `from_dict` and `params`).
fn to_toml(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(toml::Value::Integer(v.extract()?));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if let Ok(d) = v.downcast::<PyDict>() {
        let mut t = toml::map::Map::new();
        for (k, x) in d.iter() {
            let k: String = k
                .extract()
                .map_err(|_| InputError::new_err(format!("{key}: keys must be strings")))?;
            let sub = if key.is_empty() {
                k.clone()
            } else {
                format!("{key}.{k}")
            };
            t.insert(k, to_toml(&x, &sub)?);
        }
        return Ok(toml::Value::Table(t));
    }
    if let Ok(l) = v.downcast::<PyList>() {
        return Ok(toml::Value::Array(
            l.iter()
                .enumerate()
                .map(|(i, x)| to_toml(&x, &format!("{key}[{i}]")))
                .collect::<PyResult<_>>()?,
        ));
    }
    if let Ok(l) = v.downcast::<PyTuple>() {
        return Ok(toml::Value::Array(
            l.iter()
                .enumerate()
                .map(|(i, x)| to_toml(&x, &format!("{key}[{i}]")))
                .collect::<PyResult<_>>()?,
        ));
    }
    Err(InputError::new_err(format!(
        "{key}: a {} cannot be written in a problem file; expected a number, string, bool, list or dict",
        v.get_type().name()?
    )))
}

/// Reports progress to Python at the first step, at the step that reaches t_end, and at
/// most every `PERIOD` between; records the error history.
struct PyProgress {
    callback: Option<Py<PyAny>>,
    cancel: Cancel,
    /// When the callback is due (first step, last step, at most every 100 ms between).
    throttle: kpde::run::Throttle,
    /// An exception raised by the callback or a pending signal (KeyboardInterrupt).
    error: Option<PyErr>,
    history_t: Vec<f64>,
    history_error: Vec<f64>,
}

impl Progress for PyProgress {
    fn step(&mut self, t: f64, step: u64, _dt: f64, linf_error: Option<f64>) {
        self.history_t.push(t);
        self.history_error.push(linf_error.unwrap_or(f64::NAN));
        if self.error.is_some() || !self.throttle.due(t) {
            return;
        }
        if let Some(cb) = &self.callback {
            Python::with_gil(|py| {
                if let Err(e) = cb.call1(py, (t, step, linf_error)) {
                    self.error = Some(e);
                    self.cancel.cancel();
                }
            });
        }
    }
}

/// The outcome of `Problem.solve`.
#[pyclass(module = "kpde", frozen)]
struct Result {
    summary: Py<PyDict>,
    grid: Py<PyTuple>,
    rho: Py<PyAny>,
    reconstruction: Py<PyAny>,
    exact: Option<Py<PyAny>>,
    history: Py<PyDict>,
    linf_error: Option<f64>,
    steps: u64,
}

#[pymethods]
impl Result {
    /// max over steps and grid points of |ρ − [ρ]| (None without an exact solution).
    #[getter]
    fn linf_error(&self) -> Option<f64> {
        self.linf_error
    }
    /// Time steps taken.
    #[getter]
    fn steps(&self) -> u64 {
        self.steps
    }
    /// The keys and values of `kpde run --json`.
    #[getter]
    fn summary(&self, py: Python<'_>) -> Py<PyDict> {
        self.summary.clone_ref(py)
    }
    /// One 1-D coordinate array per axis.
    #[getter]
    fn grid(&self, py: Python<'_>) -> Py<PyTuple> {
        self.grid.clone_ref(py)
    }
    /// The coefficients ρ_i at t_end, in the grid's shape.
    #[getter]
    fn rho(&self, py: Python<'_>) -> Py<PyAny> {
        self.rho.clone_ref(py)
    }
    /// The reconstruction [ρ] at the grid points at t_end, in the grid's shape.
    #[getter]
    fn reconstruction(&self, py: Python<'_>) -> Py<PyAny> {
        self.reconstruction.clone_ref(py)
    }
    /// The exact solution at t_end (None when the problem gives none).
    #[getter]
    fn exact(&self, py: Python<'_>) -> Option<Py<PyAny>> {
        self.exact.as_ref().map(|e| e.clone_ref(py))
    }
    /// {"t": times of the steps, "error": the step's max |ρ − [ρ]| (NaN without exact)}.
    #[getter]
    fn history(&self, py: Python<'_>) -> Py<PyDict> {
        self.history.clone_ref(py)
    }
    fn __repr__(&self) -> String {
        match self.linf_error {
            Some(e) => format!("kpde.Result(steps={}, linf_error={e:e})", self.steps),
            None => format!("kpde.Result(steps={}, no exact solution)", self.steps),
        }
    }
}

/// Keywords the binding takes besides the named ones: the command line's switches.
const SWITCHES: [&str; 8] = [
    "no_skip",
    "no_hoist",
    "no_fold",
    "max_memory",
    "strict",
    "set",
    "tol",
    "no_estimate",
];

fn shaped<'py>(py: Python<'py>, v: Vec<f64>, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, v).reshape(shape.to_vec())?.into_any())
}

#[pymethods]
impl Problem {
    /// Solve the problem; keywords replace the file's values as the command line's options do.
    #[pyo3(signature = (h=None, eps=None, t_end=None, dt=None, cfl=None, scheme=None, threads=None, engine=None, params=None, initial=None, progress=None, out=None, **switches))]
    #[allow(clippy::too_many_arguments)]
    fn solve(
        &self,
        py: Python<'_>,
        h: Option<Bound<'_, PyAny>>,
        eps: Option<Bound<'_, PyAny>>,
        t_end: Option<Bound<'_, PyAny>>,
        dt: Option<Bound<'_, PyAny>>,
        cfl: Option<Bound<'_, PyAny>>,
        scheme: Option<String>,
        threads: Option<usize>,
        engine: Option<String>,
        params: Option<Bound<'_, PyDict>>,
        initial: Option<PyReadonlyArrayDyn<'_, f64>>,
        progress: Option<Py<PyAny>>,
        out: Option<Bound<'_, PyAny>>,
        switches: Option<Bound<'_, PyDict>>,
    ) -> PyResult<Result> {
        let opt = |v: &Option<Bound<'_, PyAny>>, key: &str| v.as_ref().map(|v| option_text(v, key)).transpose();
        let mut ov = Overrides {
            h: opt(&h, "h")?,
            eps: opt(&eps, "eps")?,
            t_end: opt(&t_end, "t_end")?,
            dt: opt(&dt, "dt")?,
            cfl: opt(&cfl, "cfl")?,
            scheme,
            ..Overrides::default()
        };
        let mut settings = Settings {
            threads,
            calibration: kpde::calibrate::load_from(kpde::calibrate::cache_file()),
            max_memory: Some(kpde::run::default_memory_limit(1)),
            ..Settings::default()
        };
        if let Some(e) = &engine {
            settings.engine = kpde::rhs::Engine::by_name(e).ok_or_else(|| {
                InputError::new_err(format!("engine = {e:?}: expected \"direct\", \"fft\" or \"auto\""))
            })?;
        }
        if let Some(sw) = &switches {
            for (k, v) in sw.iter() {
                let k: String = k.extract()?;
                match k.as_str() {
                    "no_skip" => settings.skip_empty = !v.extract::<bool>()?,
                    "no_hoist" => settings.hoist = !v.extract::<bool>()?,
                    "no_fold" => settings.fold = !v.extract::<bool>()?,
                    "strict" => ov.strict = v.extract()?,
                    "max_memory" => settings.max_memory = Some(v.extract::<f64>()? * 1024f64.powi(3)),
                    "set" => ov.set.extend(v.extract::<Vec<String>>()?),
                    "tol" => ov.tol = Some(option_text(&v, "tol")?),
                    "no_estimate" => settings.estimate = !v.extract::<bool>()?,
                    _ => {
                        return Err(PyTypeError::new_err(format!(
                            "solve() got an unexpected keyword argument '{k}' (the switches are {})",
                            SWITCHES.join(", ")
                        )))
                    }
                }
            }
        }
        if let Some(p) = &params {
            for (k, v) in p.iter() {
                let k: String = k.extract()?;
                let value = to_toml(&v, &format!("params.{k}"))?;
                ov.set.push(format!("params.{k}={value}"));
            }
        }
        // out: None writes nothing; True where the file says; a path there.
        let write = match &out {
            None => false,
            Some(o) if o.is_instance_of::<PyBool>() => o.extract::<bool>()?,
            Some(o) => {
                ov.out = Some(PathBuf::from(o.str()?.to_string()));
                true
            }
        };
        let mut loaded = load_str(&self.text, &self.file, &ov).map_err(input_error)?;
        if let Some(p) = &self.path {
            loaded.path = p.clone();
        }
        if !write {
            loaded.output = None;
            settings.write_checkpoint = false;
        }
        let grid = loaded.problem.grid(loaded.h).map_err(input_error)?;
        if let Some(a) = &initial {
            if a.shape() != grid.shape() {
                return Err(InputError::new_err(format!(
                    "initial: an array of shape {} was given; expected {}, the grid's points per axis (h = {})",
                    tuple_text(a.shape()),
                    tuple_text(grid.shape()),
                    loaded.h
                )));
            }
            let values: Vec<f64> = a.as_array().iter().copied().collect();
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(InputError::new_err(format!(
                    "initial: value {} at flat index {i} is not finite",
                    values[i]
                )));
            }
            settings.initial = Some(Arc::from(values));
        }
        let mut run = Run::new(loaded, ov, settings, None, 1).map_err(|e| run_error(py, e))?;
        // tol (the keyword or the file's [discretisation] tol): pilots choose h and ε.
        if run.loaded.tol.is_some() {
            if initial.is_some() {
                return Err(InputError::new_err(
                    "initial: not with tol, which chooses the grid (give h and eps instead)",
                ));
            }
            py.allow_threads(|| run.plan_tolerance())
                .map_err(|e| run_error(py, e))?;
        }
        let grid = run.loaded.problem.grid(run.loaded.h).map_err(input_error)?;
        let cancel = Cancel::new();
        let mut progress = PyProgress {
            callback: progress,
            cancel: cancel.clone(),
            throttle: kpde::run::Throttle::new(run.loaded.problem.t_end),
            error: None,
            history_t: Vec::new(),
            history_error: Vec::new(),
        };
        // The solve runs on its own thread (on a pool of `threads` workers if given); this
        // thread, the caller's, waits without the GIL and checks Python's signals every
        // 20 ms: Python runs its handlers (Ctrl-C → KeyboardInterrupt) only on the main
        // thread, so the check must happen here. A pending signal cancels the run, which
        // stops at the end of a step.
        let (result, pending) = std::thread::scope(|s| {
            let progress = &mut progress;
            let (run, cancel_ref) = (&run, &cancel);
            let handle = s.spawn(move || run.execute(progress, cancel_ref));
            let mut pending = None;
            while !handle.is_finished() {
                py.allow_threads(|| std::thread::sleep(Duration::from_millis(20)));
                if pending.is_none() {
                    if let Err(e) = py.check_signals() {
                        pending = Some(e);
                        cancel.cancel();
                    }
                }
            }
            (handle.join(), pending)
        });
        if let Some(e) = pending.or_else(|| progress.error.take()) {
            return Err(e);
        }
        let result = result.map_err(|_| PyRuntimeError::new_err("the solver thread panicked"))?;
        let summary = result.map_err(|e| run_error(py, e))?;
        let json = py.import("json")?.call_method1("loads", (summary.render(true),))?;
        let summary_dict = json.downcast_into::<PyDict>()?;
        let l = &run.loaded;
        let sol = &summary.solution;
        let shape = grid.shape().to_vec();
        // [ρ] and the exact solution at t_end, from the final coefficients.
        let (recon, exact) = py.allow_threads(|| {
            let mut semi = kpde::rhs::SemiDiscrete::with_engine(
                grid.clone(),
                &l.kernel,
                l.eps,
                l.problem.flux.clone(),
                kpde::rhs::Engine::Direct,
            );
            semi.require_values();
            semi.convolve(&sol.state);
            let recon = semi.reconstruction().to_vec();
            let exact = l.problem.exact.as_ref().map(|f| {
                let mut x = vec![0.0; grid.dim()];
                (0..grid.len())
                    .map(|i| {
                        grid.point(i, &mut x);
                        f.at(sol.t_end, &x)
                    })
                    .collect::<Vec<f64>>()
            });
            (recon, exact)
        });
        let axes: Vec<Bound<'_, PyAny>> = (0..grid.dim())
            .map(|d| PyArray1::from_vec(py, (0..shape[d]).map(|i| grid.coord(d, i)).collect()).into_any())
            .collect();
        let history = PyDict::new(py);
        history.set_item("t", PyArray1::from_vec(py, std::mem::take(&mut progress.history_t)))?;
        history.set_item(
            "error",
            PyArray1::from_vec(py, std::mem::take(&mut progress.history_error)),
        )?;
        Ok(Result {
            summary: summary_dict.unbind(),
            grid: PyTuple::new(py, axes)?.unbind(),
            rho: shaped(py, sol.state.clone(), &shape)?.unbind(),
            reconstruction: shaped(py, recon, &shape)?.unbind(),
            exact: exact.map(|e| shaped(py, e, &shape).map(Bound::unbind)).transpose()?,
            history: history.unbind(),
            linf_error: sol.errors.as_ref().map(|e| e.linf_error),
            steps: sol.steps,
        })
    }

    /// What `kpde check` prints, as a dict (label → text; continuation lines joined).
    fn check<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let loaded = load_str(&self.text, &self.file, &Overrides::default()).map_err(input_error)?;
        let settings = Settings {
            calibration: kpde::calibrate::load_from(kpde::calibrate::cache_file()),
            max_memory: Some(kpde::run::default_memory_limit(1)),
            ..Settings::default()
        };
        let run = Run::new(loaded, Overrides::default(), settings, None, 1).map_err(|e| run_error(py, e))?;
        let report = kpde::check::check(&run, "auto").map_err(|e| run_error(py, e))?;
        let d = PyDict::new(py);
        let mut last = String::new();
        for (label, text) in &report.lines {
            if label.is_empty() && !last.is_empty() {
                let prev: String = d.get_item(&last)?.map(|v| v.extract()).transpose()?.unwrap_or_default();
                d.set_item(&last, format!("{prev}\n{text}"))?;
            } else {
                d.set_item(label, text)?;
                last = label.clone();
            }
        }
        Ok(d)
    }

    /// A convergence study over h × eps (or the paper's table): the errors as arrays, and the
    /// fit of C1 eps^a + C2 h^b / eps^c.
    #[pyo3(signature = (h=None, eps=None, ratio=None, paper_table=false, dt_over_eps=None, jobs=None, set=None))]
    #[allow(clippy::too_many_arguments)]
    fn sweep<'py>(
        &self,
        py: Python<'py>,
        h: Option<Vec<f64>>,
        eps: Option<Vec<f64>>,
        ratio: Option<f64>,
        paper_table: bool,
        dt_over_eps: Option<f64>,
        jobs: Option<usize>,
        set: Option<Vec<String>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        // The sweep reads its file; a problem given as text gets a temporary one.
        let tmp;
        let file = match &self.path {
            Some(p) => p.clone(),
            None => {
                tmp = std::env::temp_dir().join(format!("kpde-sweep-{}-{:p}.kpde", std::process::id(), self));
                std::fs::write(&tmp, &self.text).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
                tmp.clone()
            }
        };
        let req = kpde::sweep::SweepRequest {
            file: file.clone(),
            h,
            eps,
            ratio,
            paper_table,
            fit_paper_values: false,
            compare_paper: false,
            dt_over_eps,
            jobs: jobs.unwrap_or_else(rayon_threads).max(1),
            set: set.unwrap_or_default(),
            direct_over_fft: kpde::calibrate::load_from(kpde::calibrate::cache_file()).direct_over_fft,
            keep: None,
        };
        let report = py.allow_threads(|| kpde::sweep::sweep(&req, &|_| {}));
        if self.path.is_none() {
            let _ = std::fs::remove_file(&file);
        }
        let report = report.map_err(input_error)?;
        let d = PyDict::new(py);
        let pick =
            |f: &dyn Fn(&kpde::sweep::EntryResult) -> f64| -> Vec<f64> { report.results.iter().map(f).collect() };
        d.set_item("h", PyArray1::from_vec(py, pick(&|r| r.h)))?;
        d.set_item("eps", PyArray1::from_vec(py, pick(&|r| r.eps)))?;
        d.set_item(
            "linf_error",
            PyArray1::from_vec(py, pick(&|r| r.outcome.as_ref().map_or(f64::NAN, |v| v.linf_error))),
        )?;
        d.set_item(
            "wall_seconds",
            PyArray1::from_vec(py, pick(&|r| r.outcome.as_ref().map_or(f64::NAN, |v| v.wall_seconds))),
        )?;
        match &report.fit {
            Some(f) => {
                let fit = PyDict::new(py);
                for (k, v) in [
                    ("c1", f.c1),
                    ("a", f.a),
                    ("c2", f.c2),
                    ("b", f.b),
                    ("c", f.c),
                    ("rms_log_residual", f.rms_log_residual),
                ] {
                    fit.set_item(k, v)?;
                }
                d.set_item("fit", fit)?;
            }
            None => d.set_item("fit", py.None())?,
        }
        d.set_item("markdown", &report.markdown)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!("kpde.Problem({:?})", self.file)
    }
}

/// A shape as Python writes a tuple: (3, 3), (65,).
fn tuple_text(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

fn rayon_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A run's error as the Python exception: bad input → InputError, a failed solve →
/// SolveError with `.summary`.
fn run_error(py: Python<'_>, e: RunError) -> PyErr {
    match e.exit_code() {
        2 => InputError::new_err(e.to_string()),
        _ => {
            let err = SolveError::new_err(e.to_string());
            let summary = PyDict::new(py);
            let _ = summary.set_item("status", "failed");
            let _ = summary.set_item("message", e.to_string());
            if let RunError::Failed { source, .. } = &e {
                if let Some(last) = source.last_state() {
                    let _ = summary.set_item("last_finite_t", last.t);
                }
                if let kpde::solve::SolveError::Guard { warning, .. } = source.as_ref() {
                    let _ = summary.set_item("warning", warning.message.clone());
                }
            }
            let _ = err.value(py).setattr("summary", summary);
            err
        }
    }
}

/// Load a `.kpde` problem file.
#[pyfunction]
fn load(path: PathBuf) -> PyResult<Problem> {
    let text = std::fs::read_to_string(&path)
        .map_err(|e| InputError::new_err(format!("{}: cannot read the problem file: {e}", path.display())))?;
    Problem::new(text, path.display().to_string(), Some(path))
}

/// A problem from the text of a `.kpde` file.
#[pyfunction]
#[pyo3(signature = (text, name="<string>"))]
fn loads(text: String, name: &str) -> PyResult<Problem> {
    Problem::new(text, name.to_string(), None)
}

/// A problem from the file's tables as nested dicts (e.g. from tomllib).
#[pyfunction]
#[pyo3(signature = (d, name="<dict>"))]
fn from_dict(d: Bound<'_, PyDict>, name: &str) -> PyResult<Problem> {
    let value = to_toml(d.as_any(), "")?;
    let text = toml::to_string(&value).map_err(|e| InputError::new_err(format!("{name}: {e}")))?;
    Problem::new(text, name.to_string(), None)
}

/// A Wendland kernel combination: eval(r), its weights, scales and moments.
#[pyclass(module = "kpde", frozen)]
struct Kernel {
    report: kpde::kernel::KernelReport,
}

#[pymethods]
impl Kernel {
    /// The radial profile η(r) of ζ(x) = η(|x|), at r (a number or an array).
    fn eval<'py>(&self, py: Python<'py>, r: Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let k = &self.report.kernel;
        if let Ok(v) = r.extract::<f64>() {
            return Ok(PyFloat::new(py, k.eta(v)).into_any());
        }
        let a: PyReadonlyArrayDyn<'_, f64> = r.extract()?;
        let shape = a.shape().to_vec();
        let v: Vec<f64> = a.as_array().iter().map(|&x| k.eta(x)).collect();
        shaped(py, v, &shape)
    }
    /// The combination's weights (one per scale).
    #[getter]
    fn weights(&self) -> Vec<f64> {
        self.report.kernel.weights().to_vec()
    }
    /// The scales a_j.
    #[getter]
    fn scales(&self) -> Vec<f64> {
        self.report.kernel.scales().to_vec()
    }
    /// The radial moments the kernel report computes (`kpde kernels`).
    #[getter]
    fn moments(&self) -> Vec<f64> {
        self.report.moments.clone()
    }
    /// The support radius.
    #[getter]
    fn support(&self) -> f64 {
        self.report.kernel.support()
    }
    fn __repr__(&self) -> String {
        self.report.kernel.describe()
    }
}

/// The kernel of dimension `dim`, Wendland smoothness `k` and order `order`.
#[pyfunction]
#[pyo3(signature = (dim, k, order, scales=None))]
fn kernel(dim: usize, k: usize, order: usize, scales: Option<Vec<f64>>) -> PyResult<Kernel> {
    let report = kpde::kernel::KernelReport::new(dim, k, order, scales.as_deref()).map_err(input_error)?;
    Ok(Kernel { report })
}

/// kpde: kernel-based Eulerian solvers for ∂t ρ + f(t, x, ρ, ∇ρ) = 0.
#[pymodule]
#[pyo3(name = "kpde")]
fn kpde_python(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_function(wrap_pyfunction!(loads, m)?)?;
    m.add_function(wrap_pyfunction!(from_dict, m)?)?;
    m.add_function(wrap_pyfunction!(kernel, m)?)?;
    m.add_class::<Problem>()?;
    m.add_class::<Result>()?;
    m.add_class::<Kernel>()?;
    m.add("InputError", m.py().get_type::<InputError>())?;
    m.add("SolveError", m.py().get_type::<SolveError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
