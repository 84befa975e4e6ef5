//! The bodies of `POST /api/check` and `POST /api/runs`, read field by field so that each
//! mistake is named: `{problem, name?, settings?: {h, eps, t_end, dt, cfl, scheme, threads,
//! engine, tol, params: {…}, frames, slice_axis}}`. Unknown fields are refused.

use crate::problem::load::Overrides;
use crate::rhs::Engine;
use serde_json::{Map, Value};

/// Frames per run when the request does not say.
pub const DEFAULT_FRAMES: usize = 100;
/// Most frames a run may ask for (each holds up to three arrays of 256 × 256 values).
pub const MAX_FRAMES: usize = 1000;

/// What the live view shows, beyond the run's settings.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewSettings {
    /// Frames in the run, spread in t, t = 0 and t_end included.
    pub frames: usize,
    /// 3-D: the axis normal to the mid-plane slice shown (default 2, the plane z = mid).
    pub slice_axis: usize,
}

/// A parsed request body.
#[derive(Clone, Debug)]
pub struct RunRequest {
    /// The problem text.
    pub problem: String,
    /// The name it is loaded as (error messages name it): `name`, else `playground.kpde`.
    pub name: String,
    /// The command line's equivalents of the settings.
    pub overrides: Overrides,
    /// `threads`.
    pub threads: Option<usize>,
    /// `engine`.
    pub engine: Engine,
    /// Its name as given (`kpde check` quotes it).
    pub engine_name: String,
    /// `frames`, `slice_axis`.
    pub view: ViewSettings,
}

/// The name a posted problem is loaded as when the request gives none.
pub const DEFAULT_NAME: &str = "playground.kpde";

fn describe(v: &Value) -> String {
    let s = v.to_string();
    if s.len() > 60 {
        format!("{}…", &s[..s.char_indices().nth(57).map_or(s.len(), |(i, _)| i)])
    } else {
        s
    }
}

/// A number or a constant expression in quotes, as the loader reads `--h` and its kind.
fn number_or_expression(key: &str, v: &Value) -> Result<String, String> {
    match v {
        Value::Number(n) => match n.as_f64() {
            // Display prints the shortest digits that read back as the same f64, with no
            // exponent, which the constant-expression reader takes as written.
            Some(x) if x.is_finite() => Ok(format!("{x}")),
            _ => Err(format!("settings.{key}: {n} is not a finite number")),
        },
        Value::String(s) if !s.trim().is_empty() => Ok(s.clone()),
        other => Err(format!(
            "settings.{key}: {}; expected a number or a constant expression in quotes (\"2^-7\")",
            describe(other)
        )),
    }
}

fn whole(key: &str, v: &Value, lo: usize, hi: usize) -> Result<usize, String> {
    match v.as_u64().and_then(|u| usize::try_from(u).ok()) {
        Some(n) if (lo..=hi).contains(&n) => Ok(n),
        _ => Err(format!(
            "settings.{key}: {}; expected an integer from {lo} to {hi}",
            describe(v)
        )),
    }
}

impl RunRequest {
    /// Parse a request body.
    pub fn parse(body: &[u8]) -> Result<RunRequest, String> {
        let v: Value = serde_json::from_slice(body).map_err(|e| format!("the request body is not JSON: {e}"))?;
        let Value::Object(o) = v else {
            return Err(format!(
                "the request body is {}; expected an object {{\"problem\": TEXT, \"settings\": {{…}}}}",
                describe(&v)
            ));
        };
        let mut problem = None;
        let mut name = DEFAULT_NAME.to_string();
        let mut settings = Map::new();
        for (k, v) in o {
            match (k.as_str(), v) {
                ("problem", Value::String(s)) => problem = Some(s),
                ("name", Value::String(s)) if !s.is_empty() => name = s,
                ("settings", Value::Object(m)) => settings = m,
                ("settings", Value::Null) => {}
                (k @ ("problem" | "name" | "settings"), v) => {
                    let what = match k {
                        "problem" => "the problem file's text as a string",
                        "name" => "a file name as a non-empty string",
                        _ => "an object",
                    };
                    return Err(format!("{k}: {}; expected {what}", describe(&v)));
                }
                (k, _) => {
                    return Err(format!(
                        "unknown field '{k}' in the request body; expected problem, name and settings"
                    ))
                }
            }
        }
        let problem = problem.ok_or("the request body has no 'problem' (the problem file's text)")?;
        let mut r = RunRequest {
            problem,
            name,
            overrides: Overrides::default(),
            threads: None,
            engine: Engine::Auto,
            engine_name: "auto".into(),
            view: ViewSettings {
                frames: DEFAULT_FRAMES,
                slice_axis: 2,
            },
        };
        for (k, v) in settings {
            if v.is_null() {
                continue;
            }
            let ov = &mut r.overrides;
            match k.as_str() {
                "h" => ov.h = Some(number_or_expression(&k, &v)?),
                "eps" => ov.eps = Some(number_or_expression(&k, &v)?),
                "t_end" => ov.t_end = Some(number_or_expression(&k, &v)?),
                "dt" => ov.dt = Some(number_or_expression(&k, &v)?),
                "cfl" => ov.cfl = Some(number_or_expression(&k, &v)?),
                "tol" => ov.tol = Some(number_or_expression(&k, &v)?),
                "scheme" => match v {
                    Value::String(s) => ov.scheme = Some(s),
                    other => {
                        return Err(format!(
                            "settings.scheme: {}; expected a scheme's name",
                            describe(&other)
                        ))
                    }
                },
                "threads" => r.threads = Some(whole(&k, &v, 1, 1024)?),
                "engine" => {
                    r.engine = v.as_str().and_then(Engine::by_name).ok_or_else(|| {
                        format!(
                            "settings.engine: {}; expected \"direct\", \"fft\" or \"auto\"",
                            describe(&v)
                        )
                    })?;
                    r.engine_name = v.as_str().unwrap_or_default().to_string();
                }
                "frames" => r.view.frames = whole(&k, &v, 2, MAX_FRAMES)?,
                "slice_axis" => r.view.slice_axis = whole(&k, &v, 0, 2)?,
                "params" => {
                    let Value::Object(m) = v else {
                        return Err(format!(
                            "settings.params: {}; expected an object of numbers by name",
                            describe(&v)
                        ));
                    };
                    for (name, value) in m {
                        let key = format!("params.{name}");
                        let text = number_or_expression(&key, &value)?;
                        // The loader reads --set values as TOML: a number as it is, an
                        // expression as a string.
                        let toml = match value {
                            Value::Number(_) => text,
                            _ => toml::Value::String(text).to_string(),
                        };
                        ov.set.push(format!("{key}={toml}"));
                    }
                }
                other => {
                    return Err(format!(
                        "unknown setting '{other}'; expected h, eps, t_end, dt, cfl, scheme, threads, engine, \
                         tol, params, frames or slice_axis"
                    ))
                }
            }
        }
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<RunRequest, String> {
        RunRequest::parse(s.as_bytes())
    }

    #[test]
    fn settings_become_the_command_lines_values() {
        let r = parse(
            r#"{"problem": "dim = 1", "name": "b.kpde", "settings": {"h": 0.0078125, "eps": "2^-5",
                "scheme": "ssprk3", "threads": 2, "engine": "direct", "frames": 7, "params": {"delta": 0.25, "c": "pi/4"}}}"#,
        )
        .unwrap();
        assert_eq!(r.name, "b.kpde");
        assert_eq!(r.overrides.h.as_deref(), Some("0.0078125"));
        assert_eq!(r.overrides.eps.as_deref(), Some("2^-5"));
        assert_eq!(r.overrides.scheme.as_deref(), Some("ssprk3"));
        assert_eq!(r.threads, Some(2));
        assert_eq!(r.engine, Engine::Direct);
        assert_eq!(r.view.frames, 7);
        // By name (a JSON object has no order); each --set names one parameter.
        assert_eq!(r.overrides.set, ["params.c=\"pi/4\"", "params.delta=0.25"]);
        let d = parse(r#"{"problem": "x"}"#).unwrap();
        assert_eq!(
            (d.name.as_str(), d.view.frames, d.view.slice_axis),
            (DEFAULT_NAME, DEFAULT_FRAMES, 2)
        );
    }

    #[test]
    fn each_mistake_is_named() {
        for (body, says) in [
            ("{", "not JSON"),
            ("[1]", "expected an object"),
            (r#"{"settings": {}}"#, "no 'problem'"),
            (r#"{"problem": 3}"#, "problem: 3"),
            (r#"{"problem": "", "colour": 1}"#, "unknown field 'colour'"),
            (r#"{"problem": "", "settings": {"hh": 1}}"#, "unknown setting 'hh'"),
            (r#"{"problem": "", "settings": {"h": true}}"#, "settings.h: true"),
            (r#"{"problem": "", "settings": {"threads": 0}}"#, "settings.threads: 0"),
            (r#"{"problem": "", "settings": {"frames": 1}}"#, "settings.frames: 1"),
            (r#"{"problem": "", "settings": {"engine": "gpu"}}"#, "settings.engine"),
            (r#"{"problem": "", "settings": {"params": [1]}}"#, "settings.params"),
            (
                r#"{"problem": "", "settings": {"params": {"a": false}}}"#,
                "settings.params.a",
            ),
            (
                r#"{"problem": "", "settings": {"slice_axis": 3}}"#,
                "settings.slice_axis",
            ),
        ] {
            let e = parse(body).err().unwrap_or_else(|| panic!("{body} accepted"));
            assert!(e.contains(says), "{body}: {e}");
        }
    }
}
