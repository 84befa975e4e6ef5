//! `kpde serve` over real sockets: the binary started on 127.0.0.1, port 0, and driven with an
//! HTTP client. The truth is the command line: a served run's summary must be `kpde run
//! --json`'s, and bad input must get the command line's message.
#![cfg(feature = "serve")]

use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_kpde")
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A `kpde serve` process; SIGTERM when dropped.
struct Server {
    child: Child,
    url: String,
}

impl Server {
    fn start(args: &[&str]) -> Server {
        let mut child = Command::new(bin())
            .arg("serve")
            .args(args)
            .args(["--port", "0"])
            .current_dir(root())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("kpde serve starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        let url = line
            .trim()
            .strip_prefix("kpde serve: ")
            .unwrap_or_else(|| panic!("first line {line:?}"))
            .to_string();
        assert!(url.starts_with("http://127.0.0.1:") && url.ends_with('/'), "{url}");
        Server { child, url }
    }

    fn get(&self, path: &str) -> (u16, String) {
        answer(ureq::get(&format!("{}{path}", self.url)).call())
    }

    fn post(&self, path: &str, body: &str) -> (u16, Value) {
        let (code, text) = answer(
            ureq::post(&format!("{}{path}", self.url))
                .set("content-type", "application/json")
                .send_string(body),
        );
        (
            code,
            serde_json::from_str(&text).unwrap_or_else(|_| json!({"text": text})),
        )
    }

    fn delete(&self, path: &str) -> u16 {
        answer(ureq::delete(&format!("{}{path}", self.url)).call()).0
    }

    /// Start a run of `text` (loaded as `name`) with `settings`; its id.
    fn run(&self, name: &str, text: &str, settings: Value) -> u64 {
        let (code, v) = self.post(
            "api/runs",
            &json!({"problem": text, "name": name, "settings": settings}).to_string(),
        );
        assert_eq!(code, 201, "{v}");
        v["id"].as_u64().unwrap()
    }

    fn events(&self, id: u64) -> Events {
        self.events_as(id, "")
    }

    /// The events with a query (`?encoding=base64`).
    fn events_as(&self, id: u64, query: &str) -> Events {
        let r = ureq::get(&format!("{}api/runs/{id}/events{query}", self.url))
            .call()
            .unwrap();
        assert_eq!(r.header("content-type"), Some("text/event-stream"));
        Events(BufReader::new(r.into_reader()))
    }

    fn port(&self) -> u16 {
        self.url
            .trim_end_matches('/')
            .rsplit(':')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    }

    /// SIGTERM, then the exit code.
    fn stop(mut self) -> Option<i32> {
        terminate(&self.child);
        let status = wait_for(&mut self.child, Duration::from_secs(20));
        std::mem::forget(self);
        status
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        terminate(&self.child);
        if wait_for(&mut self.child, Duration::from_secs(10)).is_none() {
            let _ = self.child.kill();
        }
    }
}

fn terminate(child: &Child) {
    // SAFETY: sending a signal to our own child process.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
}

fn wait_for(child: &mut Child, limit: Duration) -> Option<i32> {
    let start = Instant::now();
    while start.elapsed() < limit {
        if let Ok(Some(s)) = child.try_wait() {
            return s.code();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

fn answer(r: Result<ureq::Response, ureq::Error>) -> (u16, String) {
    match r {
        Ok(r) => (r.status(), r.into_string().unwrap()),
        Err(ureq::Error::Status(code, r)) => (code, r.into_string().unwrap_or_default()),
        Err(e) => panic!("{e}"),
    }
}

/// The server-sent events of a run.
struct Events(BufReader<Box<dyn Read + Send + Sync>>);

impl Events {
    /// The next event (name, data); None at the end of the stream.
    fn next(&mut self) -> Option<(String, Value)> {
        let (mut name, mut data) = (None, String::new());
        loop {
            let mut line = String::new();
            if self.0.read_line(&mut line).ok()? == 0 {
                return None;
            }
            let line = line.trim_end_matches(['\n', '\r']);
            if line.is_empty() {
                if let Some(n) = name.take() {
                    return Some((n, serde_json::from_str(&data).unwrap()));
                }
                data.clear();
            } else if let Some(n) = line.strip_prefix("event:") {
                name = Some(n.trim().to_string());
            } else if let Some(d) = line.strip_prefix("data:") {
                data.push_str(d.trim_start());
            }
        }
    }

    /// Every event up to the end of the stream.
    fn all(mut self) -> Vec<(String, Value)> {
        std::iter::from_fn(|| self.next()).collect()
    }
}

fn cli(args: &[&str], dir: &Path) -> (i32, String, String) {
    let o = Command::new(bin()).args(args).current_dir(dir).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn problem_text(name: &str) -> String {
    std::fs::read_to_string(root().join("problems").join(name)).unwrap()
}

/// Remove the figures of the process rather than of the result: times, the share of
/// instructions folding skipped (the command line's snapshot writer evaluates the exact
/// solution at its own times, which changes the count, not a value), and what depends on the
/// files a command-line run writes.
fn results_only(mut v: Value) -> Value {
    let o = v.as_object_mut().unwrap();
    for k in [
        "wall_seconds",
        "total_seconds",
        "guard_seconds",
        "fold_skipped",
        "files",
        "memory_estimate_bytes",
    ] {
        o.remove(k);
    }
    if let Some(e) = o.get_mut("error_estimate").and_then(|e| e.as_object_mut()) {
        e.remove("seconds");
        e.remove("share_of_run");
        for c in e
            .get_mut("companions")
            .and_then(|c| c.as_array_mut())
            .into_iter()
            .flatten()
        {
            c.as_object_mut().unwrap().remove("wall_seconds");
        }
    }
    v
}

#[test]
fn burgers_through_the_api_gives_the_command_lines_summary_bitwise() {
    let server = Server::start(&["problems"]);
    let text = problem_text("burgers.kpde");
    let id = server.run("problems/burgers.kpde", &text, json!({}));
    let events = server.events(id).all();
    let (last, done) = events.last().unwrap();
    assert_eq!(last, "done", "{:?}", events.iter().map(|e| &e.0).collect::<Vec<_>>());
    let out = tempfile::tempdir().unwrap();
    let out_arg = out.path().join("b").display().to_string();
    let (code, stdout, stderr) = cli(&["run", "problems/burgers.kpde", "--json", "--out", &out_arg], &root());
    assert_eq!(code, 0, "{stderr}");
    let cli_summary: Value = serde_json::from_str(stdout.trim()).unwrap();
    let served = done["summary"].clone();
    // The served run writes no snapshots, so its memory estimate leaves their buffers out.
    assert!(served["memory_estimate_bytes"].as_f64() <= cli_summary["memory_estimate_bytes"].as_f64());
    assert_eq!(results_only(served.clone()), results_only(cli_summary.clone()));
    // The page shows linf_error as the text summary writes it.
    let (_, text_out, _) = cli(&["run", "problems/burgers.kpde", "--out", &out_arg], &root());
    let want = text_out
        .split_whitespace()
        .skip_while(|w| *w != "linf_error")
        .nth(1)
        .unwrap()
        .to_string();
    assert_eq!(done["linf_error_text"], want);
    // One frame event at t = 0 (the default 100 frames; burgers takes 1172 steps).
    let frames: Vec<&Value> = events.iter().filter(|e| e.0 == "frame").map(|e| &e.1).collect();
    assert_eq!(frames.len(), 100);
    assert_eq!(frames[0]["t"], 0.0);
    assert_eq!(frames[99]["t"], 0.5);
    assert!(events.iter().any(|e| e.0 == "progress"));
}

#[test]
fn frames_are_as_many_as_asked_and_no_larger_than_the_limits() {
    let server = Server::start(&["problems"]);
    // 1-D: 16385 points, thinned to at most 4096 values per array; 5 frames.
    let id = server.run(
        "burgers.kpde",
        &problem_text("burgers.kpde"),
        json!({"h": "2^-13", "eps": "2^-7", "t_end": 0.05, "frames": 5}),
    );
    let frames: Vec<Value> = server
        .events(id)
        .all()
        .into_iter()
        .filter(|e| e.0 == "frame")
        .map(|e| e.1)
        .collect();
    assert_eq!(frames.len(), 5);
    let ts: Vec<f64> = frames.iter().map(|f| f["t"].as_f64().unwrap()).collect();
    assert_eq!(ts[0], 0.0);
    assert!((ts[4] - 0.05).abs() < 1e-12, "{ts:?}");
    assert!(ts.windows(2).all(|w| w[0] < w[1]), "{ts:?}");
    for f in &frames {
        assert_eq!(f["grid_shape"], json!([16385]));
        let n = f["rec"].as_array().unwrap().len();
        assert!(n <= 4096 && n > 1000, "{n}");
        for k in ["rho", "exact", "x"] {
            assert_eq!(f[k].as_array().unwrap().len(), n, "{k}");
        }
        assert_eq!(f["shape"], json!([n]));
        let x: Vec<f64> = f["x"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert!(x.windows(2).all(|w| w[0] < w[1]));
        assert_eq!((x[0], x[n - 1]), (-1.25, 0.75));
    }
    // 2-D: 513 × 513 points decimated to every 3rd, 171 × 171; 3 frames.
    let text = r#"title = "blob"
dim = 2
[pde]
f = "rho_x + rho_y"
initial = "exp(-40*((x - 0.5)^2 + (y - 0.5)^2))"
[domain]
lower = [0, 0]
upper = [1, 1]
t_end = 0.01
[discretisation]
h = "2^-9"
eps = "2^-6"
[time]
cfl = 0.5
"#;
    let id = server.run("blob.kpde", text, json!({"frames": 3}));
    let events = server.events(id).all();
    assert_eq!(events.last().unwrap().0, "done", "{:?}", events.last());
    let frames: Vec<&Value> = events.iter().filter(|e| e.0 == "frame").map(|e| &e.1).collect();
    assert_eq!(frames.len(), 3);
    for f in frames {
        assert_eq!(f["shape"], json!([171, 171]));
        assert_eq!(f["rec"].as_array().unwrap().len(), 171 * 171);
        assert!(f.get("exact").is_none());
        assert_eq!(f["lower"], json!([0.0, 0.0]));
        assert_eq!(f["upper"], json!([510.0 / 512.0, 510.0 / 512.0]));
    }
}

#[test]
fn the_drift_template_warns_when_it_leaves_its_box() {
    let dir = tempfile::tempdir().unwrap();
    let (code, _, err) = cli(&["new", "drift", "--dim", "1"], dir.path());
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(dir.path().join("drift.kpde")).unwrap();
    let server = Server::start(&["problems"]);
    let id = server.run("drift.kpde", &text, json!({"t_end": 4}));
    let events = server.events(id).all();
    let warnings: Vec<&Value> = events.iter().filter(|e| e.0 == "warning").map(|e| &e.1).collect();
    assert!(!warnings.is_empty(), "no warning event");
    let w = warnings[0];
    assert_eq!(w["kind"], "edge", "{w}");
    let t = w["t"].as_f64().unwrap();
    assert!((1.5..3.0).contains(&t), "{t}");
    assert_eq!(w["x"].as_array().unwrap().len(), 1);
    assert!(w["message"].as_str().unwrap().contains("edge"), "{w}");
    let (last, done) = events.last().unwrap();
    assert_eq!(last, "done");
    assert_eq!(done["summary"]["warnings"][0]["kind"], "edge");
}

/// Pause the run and wait for the step it waits at.
fn paused_step(events: &mut Events) -> u64 {
    loop {
        let (name, data) = events.next().expect("the run pauses before it ends");
        if name == "progress" && data["paused"] == true {
            return data["step"].as_u64().unwrap();
        }
        assert!(!["done", "failed", "cancelled"].contains(&name.as_str()), "{name}");
    }
}

#[test]
fn a_cancelled_run_stops_at_the_end_of_the_step_it_was_in() {
    let server = Server::start(&["problems"]);
    let id = server.run("burgers.kpde", &problem_text("burgers.kpde"), json!({}));
    let mut events = server.events(id);
    assert_eq!(server.post(&format!("api/runs/{id}/pause"), "").0, 200);
    let step = paused_step(&mut events);
    assert_eq!(server.delete(&format!("api/runs/{id}")), 202);
    let rest = events.all();
    let (last, data) = rest.last().unwrap();
    assert_eq!(last, "cancelled", "{rest:?}");
    assert_eq!(
        data["step"], step,
        "cancelled at another step than the one it waited at"
    );
    assert!(rest
        .iter()
        .all(|e| e.0 != "frame" || e.1["step"].as_u64() <= Some(step)));
    assert_eq!(
        server.delete(&format!("api/runs/{id}")),
        404,
        "a finished run is forgotten"
    );
}

#[test]
fn bad_input_gets_400_with_the_command_lines_message() {
    let server = Server::start(&["problems", "--max-points", "100000"]);
    let good = problem_text("burgers.kpde");
    let dir = tempfile::tempdir().unwrap();
    // Cases with a command-line equivalent: (name, text, settings, CLI arguments after the file).
    let broken_f = good.replace("-rho*rho_x - (1", "-rho*rho_x -* (1");
    let no_pde = good.replace("[pde]", "[pdee]");
    let syntax = good.replace("dim = 1", "dim = = 1");
    let with_cli: Vec<(&str, String, Value, Vec<&str>)> = vec![
        ("broken f", broken_f, json!({}), vec![]),
        ("unknown section", no_pde, json!({}), vec![]),
        ("TOML syntax", syntax, json!({}), vec![]),
        ("negative h", good.clone(), json!({"h": -1}), vec!["--h", "-1"]),
        (
            "unknown scheme",
            good.clone(),
            json!({"scheme": "rk9"}),
            vec!["--scheme", "rk9"],
        ),
        (
            "bad eps expression",
            good.clone(),
            json!({"eps": "2^^-7"}),
            vec!["--eps", "2^^-7"],
        ),
        (
            "bad param",
            good.clone(),
            json!({"params": {"delta": "nope"}}),
            vec!["--set", "params.delta=\"nope\""],
        ),
    ];
    let mut refused = 0;
    for (what, text, settings, args) in &with_cli {
        let (code, v) = server.post(
            "api/runs",
            &json!({"problem": text, "name": "case.kpde", "settings": settings}).to_string(),
        );
        assert_eq!(code, 400, "{what}: {v}");
        std::fs::write(dir.path().join("case.kpde"), text).unwrap();
        let mut a = vec!["run", "case.kpde"];
        a.extend(args.iter().copied());
        let (cli_code, _, stderr) = cli(&a, dir.path());
        assert_eq!(cli_code, 2, "{what}: {stderr}");
        let cli_message = stderr.lines().find_map(|l| l.strip_prefix("error: ")).unwrap();
        assert_eq!(v["error"], cli_message, "{what}");
        refused += 1;
    }
    assert!(with_cli[0].1.contains("-*"));
    let (_, v) = server.post(
        "api/check",
        &json!({"problem": with_cli[0].1, "name": "case.kpde"}).to_string(),
    );
    assert_eq!(v["key"], "pde.f", "{v}");
    // Cases of the API itself.
    for (what, body) in [
        ("not JSON", "{\"problem\": ".to_string()),
        ("not an object", "[]".to_string()),
        ("no problem", "{}".to_string()),
        ("unknown field", json!({"problem": good, "speed": 1}).to_string()),
        (
            "unknown setting",
            json!({"problem": good, "settings": {"colour": "red"}}).to_string(),
        ),
        (
            "h not a number",
            json!({"problem": good, "settings": {"h": [1]}}).to_string(),
        ),
        (
            "threads 0",
            json!({"problem": good, "settings": {"threads": 0}}).to_string(),
        ),
        (
            "frames 1",
            json!({"problem": good, "settings": {"frames": 1}}).to_string(),
        ),
        (
            "too many points",
            json!({"problem": good, "settings": {"h": "2^-17"}}).to_string(),
        ),
    ] {
        let (code, v) = server.post("api/runs", &body);
        assert_eq!(code, 400, "{what}: {v}");
        assert!(v["error"].as_str().is_some_and(|e| !e.is_empty()), "{what}: {v}");
        refused += 1;
    }
    let (_, v) = server.post(
        "api/runs",
        &json!({"problem": good, "settings": {"h": "2^-17"}}).to_string(),
    );
    assert!(v["error"].as_str().unwrap().contains("--max-points 100000"), "{v}");
    // A body over 1 MiB.
    let big = json!({"problem": "#".repeat(1 << 20)}).to_string();
    assert_eq!(server.post("api/runs", &big).0, 413);
    assert!(refused >= 10);
    // Nothing is left running.
    let (code, _) = server.get("api/problems");
    assert_eq!(code, 200);
}

#[test]
fn more_runs_than_max_runs_get_429_and_a_disconnect_cancels() {
    let server = Server::start(&["problems", "--max-runs", "1"]);
    let text = problem_text("burgers.kpde");
    let id = server.run("burgers.kpde", &text, json!({}));
    assert_eq!(server.post(&format!("api/runs/{id}/pause"), "").0, 200);
    let mut events = server.events(id);
    paused_step(&mut events);
    let body = json!({"problem": text}).to_string();
    let (code, v) = server.post("api/runs", &body);
    assert_eq!(code, 429, "{v}");
    assert!(v["error"].as_str().unwrap().contains("--max-runs 1"), "{v}");
    // The client goes away while the run waits: the server notices at its next keep-alive
    // (1 s), cancels the run, and its slot is free again.
    drop(events);
    let start = Instant::now();
    loop {
        let (code, v) = server.post("api/runs", &body);
        if code == 201 {
            let id2 = v["id"].as_u64().unwrap();
            assert_eq!(server.delete(&format!("api/runs/{id2}")), 202);
            break;
        }
        assert_eq!(code, 429, "{v}");
        assert!(
            start.elapsed() < Duration::from_secs(15),
            "the disconnected run still holds its slot"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(
        server.delete(&format!("api/runs/{id}")),
        404,
        "the disconnected run is forgotten"
    );
}

/// A raw request line, so that no client tidies the path first.
fn raw_get(port: u16, path: &str) -> u16 {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n").unwrap();
    let mut head = String::new();
    BufReader::new(s).read_line(&mut head).unwrap();
    head.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[test]
fn no_path_outside_the_served_files_is_readable() {
    let dir = tempfile::tempdir().unwrap();
    let served = dir.path().join("served");
    std::fs::create_dir(&served).unwrap();
    std::fs::write(served.join("ok.kpde"), problem_text("burgers.kpde")).unwrap();
    std::fs::write(dir.path().join("secret.kpde"), "title = \"secret\"\n").unwrap();
    std::os::unix::fs::symlink(dir.path().join("secret.kpde"), served.join("link.kpde")).unwrap();
    let server = Server::start(&[served.to_str().unwrap()]);
    let (code, list) = server.get("api/problems");
    assert_eq!(code, 200);
    let names: Vec<String> = serde_json::from_str::<Vec<Value>>(&list)
        .unwrap()
        .iter()
        .map(|e| e["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(names, ["ok.kpde"]);
    assert_eq!(server.get("api/problems/ok.kpde").0, 200);
    for path in [
        "/api/problems/link.kpde",
        "/api/problems/..%2Fsecret.kpde",
        "/api/problems/%2E%2E%2Fsecret.kpde",
        "/api/problems/../secret.kpde",
        "/api/problems/..%2F..%2FCargo.toml",
        "/api/problems/%2Fetc%2Fpasswd",
        "/assets/../Cargo.toml",
        "/assets/..%2F..%2FCargo.toml",
        "/assets/%2Fetc%2Fpasswd",
        "/../Cargo.toml",
        "/Cargo.toml",
    ] {
        let code = raw_get(server.port(), path);
        assert!(code == 404 || code == 400, "{path}: {code}");
    }
    // The page and its library are served from the binary.
    let (code, page) = server.get("");
    assert_eq!(code, 200);
    assert!(page.contains("id=\"status\"") && page.contains("uPlot.iife.min.js"));
    assert_eq!(server.get("assets/vendor/uPlot.iife.min.js").0, 200);
    assert_eq!(server.get("assets/vendor/LICENSE-uPlot.txt").0, 200);
}

#[test]
fn sigterm_cancels_the_running_solves_and_exits_0() {
    let server = Server::start(&["problems"]);
    let id = server.run("burgers.kpde", &problem_text("burgers.kpde"), json!({}));
    assert_eq!(server.post(&format!("api/runs/{id}/pause"), "").0, 200);
    let mut events = server.events(id);
    paused_step(&mut events);
    let reader = std::thread::spawn(move || events.all());
    assert_eq!(server.stop(), Some(0));
    let rest = reader.join().unwrap();
    assert_eq!(rest.last().map(|e| e.0.as_str()), Some("cancelled"), "{rest:?}");
}

#[test]
fn check_reports_as_json_with_the_files_params() {
    let server = Server::start(&["problems"]);
    let (code, v) = server.post(
        "api/check",
        &json!({"problem": problem_text("burgers.kpde"), "name": "problems/burgers.kpde"}).to_string(),
    );
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["params"], json!({"delta": 0.5}));
    assert_eq!(v["dim"], 1);
    assert_eq!(v["shape"], json!([8193]));
    let (_, want, _) = cli(&["check", "problems/burgers.kpde"], &root());
    // Every line but the memory estimate: a served run writes no snapshots, and its limit is
    // shared by --max-runs solves.
    let without_memory = |t: &str| {
        t.lines()
            .filter(|l| !l.starts_with("memory"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert_eq!(without_memory(v["text"].as_str().unwrap()), without_memory(&want));
    assert!(v["text"].as_str().unwrap().contains("\nmemory "));
}

#[test]
fn base64_frames_hold_the_json_frames_values() {
    use base64::Engine as _;
    let server = Server::start(&["problems"]);
    let text = problem_text("transport_periodic_1d.kpde");
    let frames_of = |query: &str| -> Vec<Value> {
        let id = server.run("transport_periodic_1d.kpde", &text, json!({"frames": 4}));
        let events = server.events_as(id, query).all();
        assert_eq!(events.last().unwrap().0, "done");
        events.into_iter().filter(|e| e.0 == "frame").map(|e| e.1).collect()
    };
    let (plain, packed) = (frames_of(""), frames_of("?encoding=base64"));
    assert_eq!(plain.len(), 4);
    assert_eq!(plain.len(), packed.len());
    for (j, b) in plain.iter().zip(&packed) {
        assert_eq!(b["encoding"], "base64-f32le");
        for k in ["t", "step", "shape", "lower", "upper", "linf_error"] {
            assert_eq!(j[k], b[k], "{k}");
        }
        let x = base64::engine::general_purpose::STANDARD
            .decode(b["x"].as_str().unwrap())
            .unwrap();
        let x: Vec<f64> = x.chunks(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(json!(x), j["x"], "x, every digit");
        for k in ["rho", "rec", "exact", "error"] {
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(b[k].as_str().unwrap())
                .unwrap();
            let decoded: Vec<f32> = bytes
                .chunks(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect();
            let from_json: Vec<f32> = j[k]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(decoded, from_json, "{k}");
        }
        // error is [rho] - exact, rounded once.
        let rec = j["rec"].as_array().unwrap();
        let exact = j["exact"].as_array().unwrap();
        let error = j["error"].as_array().unwrap();
        for ((r, e), d) in rec.iter().zip(exact).zip(error) {
            let (r, e, d) = (r.as_f64().unwrap(), e.as_f64().unwrap(), d.as_f64().unwrap());
            // r and e are each rounded to f32 (half an ulp) and written as the shortest
            // decimal that identifies that f32 (up to another half ulp): 2 ulps of f32 between
            // r − e and the f64 difference, which d carries to f32's relative precision.
            let ulp = f32::EPSILON as f64 * r.abs().max(e.abs());
            assert!(
                (d - (r - e)).abs() <= 2.0 * ulp + f32::EPSILON as f64 * d.abs(),
                "{r} {e} {d}"
            );
        }
    }
    let id = server.run("transport_periodic_1d.kpde", &text, json!({}));
    let (code, body) = server.get(&format!("api/runs/{id}/events?encoding=csv"));
    assert_eq!(code, 400, "{body}");
    assert!(body.contains("encoding=csv"), "{body}");
    assert_eq!(server.delete(&format!("api/runs/{id}")), 202);
}

#[test]
fn arrays_keeps_the_named_arrays_only_and_the_new_run_says_its_dimension() {
    let server = Server::start(&["problems"]);
    let text = problem_text("transport_periodic_2d.kpde");
    let (code, v) = server.post(
        "api/runs",
        &json!({"problem": text, "name": "transport_periodic_2d.kpde", "settings": {"frames": 3}}).to_string(),
    );
    assert_eq!(code, 201, "{v}");
    assert_eq!(v["dim"], 2, "{v}");
    let all = server.events_as(v["id"].as_u64().unwrap(), "?encoding=base64").all();
    let id = server.run("transport_periodic_2d.kpde", &text, json!({"frames": 3}));
    let some = server.events_as(id, "?encoding=base64&arrays=rec,error").all();
    let frames =
        |e: &[(String, Value)]| -> Vec<Value> { e.iter().filter(|e| e.0 == "frame").map(|e| e.1.clone()).collect() };
    let (all, some) = (frames(&all), frames(&some));
    assert_eq!(all.len(), 3);
    assert_eq!(all.len(), some.len());
    for (a, b) in all.iter().zip(&some) {
        assert!(b.get("rho").is_none() && b.get("exact").is_none(), "{b}");
        for k in ["t", "step", "shape", "lower", "upper", "linf_error", "rec", "error"] {
            assert_eq!(a[k], b[k], "{k}");
        }
        assert!(a.get("rho").is_some() && a.get("exact").is_some());
    }
    // A refused query does not claim the run's events: one run serves every bad query.
    let id = server.run("transport_periodic_2d.kpde", &text, json!({}));
    for bad in ["rho,velocity", "", "rec,,error"] {
        let (code, body) = server.get(&format!("api/runs/{id}/events?arrays={bad}"));
        assert_eq!(code, 400, "arrays={bad}: {body}");
        assert!(
            body.contains("expected a comma-separated list of rho, rec, exact, error"),
            "{body}"
        );
    }
    assert_eq!(server.delete(&format!("api/runs/{id}")), 202);
}

#[test]
fn a_host_beyond_loopback_is_warned_about_and_a_bad_one_refused() {
    let (code, _, stderr) = cli(&["serve", "--host", "not-an-address", "--port", "0"], &root());
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("--host not-an-address"), "{stderr}");
    let (code, _, stderr) = cli(&["serve", "problems/missing.kpde", "--port", "0"], &root());
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("problems/missing.kpde"), "{stderr}");
    let mut child = Command::new(bin())
        .args(["serve", "problems", "--host", "0.0.0.0", "--port", "0"])
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.starts_with("kpde serve: http://0.0.0.0:"), "{line}");
    terminate(&child);
    assert_eq!(wait_for(&mut child, Duration::from_secs(10)), Some(0));
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert!(err.contains("anyone who can reach this machine"), "{err}");
}
