//! The served runs: each solve on its own thread through [`Run::execute`], its events on a
//! channel that the run's event stream drains.

use super::frames::{frame, Frame, Schedule};
use super::gallery::Gallery;
use super::request::{RunRequest, ViewSettings};
use super::Config;
use crate::grid::Grid;
use crate::guards::GuardWarning;
use crate::problem::load::load_str;
use crate::run::{Cancel, Progress, Run, RunError, Settings, Throttle};
use serde_json::{json, Value};
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use tokio::sync::mpsc::{unbounded_channel, UnboundedReceiver, UnboundedSender};

/// One server-sent event: its name and its data.
pub type Message = (&'static str, Data);

/// An event's data: a JSON value, or a frame (written as JSON by the event stream, off the
/// solve's thread).
pub enum Data {
    Json(Value),
    Frame(Box<Frame>),
}

impl Data {
    /// The JSON text (a frame's arrays in `encoding`, those in `arrays`).
    pub fn to_json(&self, encoding: super::frames::Encoding, arrays: super::frames::Arrays) -> String {
        match self {
            Data::Json(v) => v.to_string(),
            Data::Frame(f) => f.to_json(encoding, arrays),
        }
    }
}

/// A refused request: the HTTP status and the message (and the key, when the loader named
/// one).
#[derive(Debug, Clone)]
pub struct Refusal {
    /// 400, 404, 409, 429.
    pub status: u16,
    /// What is wrong, as the command line says it.
    pub error: String,
    /// The problem file's key at fault (`pde.f`), when known.
    pub key: Option<String>,
}

impl Refusal {
    pub fn new(status: u16, error: impl Into<String>) -> Refusal {
        Refusal {
            status,
            error: error.into(),
            key: None,
        }
    }
    fn of(e: RunError) -> Refusal {
        let key = match &e {
            RunError::Load(l) => l.key.clone(),
            _ => None,
        };
        Refusal {
            status: 400,
            error: e.to_string(),
            key,
        }
    }
}

/// Pause and cancel, shared by the solve's thread and the requests.
#[derive(Default)]
pub struct Control {
    pub cancel: Cancel,
    paused: Mutex<bool>,
    wake: Condvar,
}

impl Control {
    pub fn set_paused(&self, on: bool) {
        *self.paused.lock().unwrap_or_else(|e| e.into_inner()) = on;
        self.wake.notify_all();
    }
    fn is_paused(&self) -> bool {
        *self.paused.lock().unwrap_or_else(|e| e.into_inner()) && !self.cancel.is_cancelled()
    }
    pub fn stop(&self) {
        self.cancel.cancel();
        self.set_paused(false);
    }
    /// Block while paused and not cancelled.
    fn wait_while_paused(&self) {
        let mut p = self.paused.lock().unwrap_or_else(|e| e.into_inner());
        while *p && !self.cancel.is_cancelled() {
            p = self
                .wake
                .wait_timeout(p, std::time::Duration::from_millis(200))
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}

/// A run the server knows.
pub struct Handle {
    pub control: Arc<Control>,
    /// The events, until a client takes them.
    pub events: Mutex<Option<UnboundedReceiver<Message>>>,
    /// The solve's thread has ended.
    pub finished: Arc<AtomicBool>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

/// The server's state.
pub struct App {
    pub config: Config,
    pub gallery: Gallery,
    runs: Mutex<HashMap<u64, Arc<Handle>>>,
    /// Solves being prepared or running.
    active: Arc<AtomicUsize>,
    next_id: AtomicU64,
    stopping: tokio::sync::Notify,
    stopped: AtomicBool,
}

/// Give the slot back when dropped.
struct Slot(Arc<AtomicUsize>);
impl Drop for Slot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

impl App {
    pub fn new(config: Config, gallery: Gallery) -> App {
        App {
            config,
            gallery,
            runs: Mutex::new(HashMap::new()),
            active: Arc::new(AtomicUsize::new(0)),
            next_id: AtomicU64::new(1),
            stopping: tokio::sync::Notify::new(),
            stopped: AtomicBool::new(false),
        }
    }

    fn settings(&self, r: &RunRequest) -> Settings {
        Settings {
            threads: r.threads,
            engine: r.engine,
            calibration: self.config.calibration.clone(),
            max_memory: Some(self.config.max_memory),
            // A served run writes no files: no checkpoint when stopped, no output directory.
            write_checkpoint: false,
            ..Settings::default()
        }
    }

    /// Load, check and plan a request's run as `kpde run` would (the same messages), within
    /// the server's limits; the run and its grid.
    pub fn prepare(&self, r: &RunRequest) -> Result<(Run, Grid), Refusal> {
        let mut loaded = load_str(&r.problem, &r.name, &r.overrides).map_err(|e| Refusal::of(e.into()))?;
        // Untrusted text names no directory to write into.
        loaded.output = None;
        let mut run = Run::new(loaded, r.overrides.clone(), self.settings(r), None, 1).map_err(Refusal::of)?;
        run.plan_tolerance().map_err(Refusal::of)?;
        let l = &run.loaded;
        let grid = l
            .problem
            .grid(l.h)
            .map_err(|e| Refusal::new(400, format!("{}: discretisation.h: {e}", r.name)))?;
        if grid.len() > self.config.max_points {
            return Err(Refusal::new(
                400,
                format!(
                    "{}: discretisation.h: h = {} gives a grid of {} points {:?}, more than the server's \
                     --max-points {}; use a larger h (or start kpde serve with a larger --max-points)",
                    r.name,
                    l.h,
                    grid.len(),
                    grid.shape(),
                    self.config.max_points
                ),
            ));
        }
        Ok((run, grid))
    }

    /// `kpde check`'s report for a request, as JSON.
    pub fn check(&self, r: &RunRequest) -> Result<Value, Refusal> {
        let (run, _) = self.prepare(r)?;
        let report = crate::check::check(&run, &r.engine_name).map_err(Refusal::of)?;
        let lines: Vec<Value> = report
            .lines
            .iter()
            .map(|(label, text)| json!({"label": label, "text": text}))
            .collect();
        let l = &run.loaded;
        Ok(json!({
            "file": r.name,
            "title": l.problem.title,
            "dim": l.problem.dim,
            "lower": l.problem.lower,
            "upper": l.problem.upper,
            "t_end": l.problem.t_end,
            "h": l.h,
            "eps": l.eps,
            "scheme": l.scheme_name,
            "has_exact": l.problem.exact.is_some(),
            "params": numeric_params(&r.problem),
            "lines": lines,
            "shape": report.shape,
            "taps": report.taps,
            "engine": report.engine,
            "stable_dt": report.stable_dt,
            "dt": report.dt,
            "steps": report.steps,
            "memory_bytes": report.memory_bytes,
            "warnings": report.warnings,
            "text": report.to_string(),
        }))
    }

    /// Take a slot for a new solve, or 429.
    fn slot(&self) -> Result<Slot, Refusal> {
        let max = self.config.max_runs;
        let n = self.active.fetch_add(1, Ordering::SeqCst);
        let slot = Slot(self.active.clone());
        if n >= max || self.stopped.load(Ordering::SeqCst) {
            return Err(Refusal::new(
                429,
                format!("{max} runs are solving already (kpde serve --max-runs {max}); stop one or wait for it to end"),
            ));
        }
        Ok(slot)
    }

    /// Start a run: 201's id and the problem's dimension, or why not.
    pub fn start(&self, r: RunRequest) -> Result<(u64, usize), Refusal> {
        let slot = self.slot()?;
        let (run, grid) = self.prepare(&r)?;
        let id = self.next_id.fetch_add(1, Ordering::SeqCst);
        let (tx, rx) = unbounded_channel();
        let control = Arc::new(Control::default());
        let finished = Arc::new(AtomicBool::new(false));
        let dim = grid.dim();
        let mut feed = Feed::new(tx, control.clone(), grid, &r.view, run.loaded.problem.t_end);
        let done = finished.clone();
        let thread = std::thread::Builder::new()
            .name(format!("kpde-run-{id}"))
            .spawn(move || {
                let _slot = slot;
                let cancel = feed.control.cancel.clone();
                let result = run.execute(&mut feed, &cancel);
                feed.finish(&run, result);
                done.store(true, Ordering::SeqCst);
            })
            .map_err(|e| Refusal::new(503, format!("could not start the solve's thread: {e}")))?;
        let handle = Arc::new(Handle {
            control,
            events: Mutex::new(Some(rx)),
            finished,
            thread: Mutex::new(Some(thread)),
        });
        self.runs.lock().unwrap_or_else(|e| e.into_inner()).insert(id, handle);
        Ok((id, dim))
    }

    pub fn get(&self, id: u64) -> Option<Arc<Handle>> {
        self.runs.lock().unwrap_or_else(|e| e.into_inner()).get(&id).cloned()
    }

    /// Forget a run (its thread, if still going, stops by its cancel token).
    pub fn remove(&self, id: u64) {
        self.runs.lock().unwrap_or_else(|e| e.into_inner()).remove(&id);
    }

    /// Cancel every run, and refuse new ones.
    pub fn cancel_all(&self) {
        self.stopped.store(true, Ordering::SeqCst);
        for h in self.runs.lock().unwrap_or_else(|e| e.into_inner()).values() {
            h.control.stop();
        }
        self.stopping.notify_waiters();
        self.stopping.notify_one();
    }

    /// Resolves once [`cancel_all`](Self::cancel_all) was called.
    pub async fn stopping(&self) {
        if self.stopped.load(Ordering::SeqCst) {
            return;
        }
        self.stopping.notified().await;
    }

    /// Wait for every solve's thread to end (each stops at the end of its step once
    /// cancelled).
    pub fn join_all(&self) {
        let handles: Vec<Arc<Handle>> = self
            .runs
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .drain()
            .map(|(_, h)| h)
            .collect();
        for h in handles {
            h.control.stop();
            if let Some(t) = h.thread.lock().unwrap_or_else(|e| e.into_inner()).take() {
                let _ = t.join();
            }
        }
    }
}

/// The `[params]` of a problem text that are numbers (a slider each), in file order.
pub fn numeric_params(text: &str) -> Value {
    let table: Option<toml::Table> = toml::from_str(text).ok();
    let mut out = serde_json::Map::new();
    if let Some(p) = table.as_ref().and_then(|t| t.get("params")).and_then(|p| p.as_table()) {
        for (k, v) in p {
            if let Some(x) = v.as_float().or_else(|| v.as_integer().map(|i| i as f64)) {
                out.insert(k.clone(), json!(x));
            }
        }
    }
    Value::Object(out)
}

/// The run's [`Progress`]: steps (throttled), warnings and frames become events.
struct Feed {
    tx: UnboundedSender<Message>,
    control: Arc<Control>,
    grid: Grid,
    slice_axis: usize,
    schedule: Schedule,
    throttle: Throttle,
    last_error: Option<f64>,
    warnings: Vec<GuardWarning>,
}

impl Feed {
    fn new(tx: UnboundedSender<Message>, control: Arc<Control>, grid: Grid, view: &ViewSettings, t_end: f64) -> Feed {
        Feed {
            tx,
            control,
            grid,
            slice_axis: view.slice_axis,
            schedule: Schedule::new(view.frames, t_end),
            throttle: Throttle::new(t_end),
            last_error: None,
            warnings: Vec::new(),
        }
    }

    fn send(&self, name: &'static str, data: Value) {
        // A client that has gone away is no error of the solve's (its stream's drop cancels it).
        let _ = self.tx.send((name, Data::Json(data)));
    }

    /// The one final event: done, failed or cancelled.
    fn finish(&self, run: &Run, result: Result<crate::run::Summary, RunError>) {
        match result {
            Ok(summary) => {
                let text = summary.linf_error.map(crate::run::linf_error_text);
                self.send("done", json!({"summary": summary.to_json(), "linf_error_text": text}));
            }
            Err(RunError::Interrupted { t, step, .. }) => self.send("cancelled", json!({"t": t, "step": step})),
            Err(e) => {
                let mut summary = run.failure_head(&self.warnings);
                let message = e.to_string();
                if let RunError::Failed { source, .. } = &e {
                    summary = crate::output::failure_summary(summary, source);
                } else if let Some(o) = summary.as_object_mut() {
                    o.insert("message".into(), json!(message));
                }
                self.send("failed", json!({"summary": summary, "error": message}));
            }
        }
    }
}

impl Progress for Feed {
    fn step(&mut self, t: f64, step: u64, dt: f64, linf_error: Option<f64>) {
        self.last_error = linf_error;
        let paused = self.control.is_paused();
        if self.throttle.due(t) || paused {
            // A run that pauses says at which step it waits (a DELETE then ends it there).
            self.send(
                "progress",
                json!({"t": t, "step": step, "dt": dt, "linf_error": linf_error, "paused": paused}),
            );
        }
        if paused {
            self.control.wait_while_paused();
        }
    }
    fn warning(&mut self, w: &GuardWarning) {
        self.warnings.push(w.clone());
        // {kind, t, x, message}, as the summary's `warnings` hold it.
        self.send("warning", json!(w));
    }
    fn takes_frames(&self) -> bool {
        true
    }
    fn wants_frame(&self, t: f64, last: bool) -> bool {
        self.schedule.wants(t, last)
    }
    fn frame(&mut self, t: f64, step: u64, state: &[f64], recon: &[f64], exact: Option<&[f64]>) {
        self.schedule.taken(t);
        // At t = 0 no step has reported an error yet: the same max|ρ − [ρ]| over the grid.
        let linf = match (step, exact) {
            (0, Some(e)) => Some(crate::guards::max_abs_difference(e, recon).0),
            _ => self.last_error,
        };
        let f = frame(&self.grid, self.slice_axis, t, step, state, recon, exact, linf);
        let _ = self.tx.send(("frame", Data::Frame(Box::new(f))));
    }
}
