//! The served problem files: named by their file names, looked up by name only, so no request
//! can reach a path outside them (`..`, absolute paths and symlinks out of a folder are never
//! a name in the table).

use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A gallery entry as `GET /api/problems` lists it.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Entry {
    /// The file name (`burgers.kpde`).
    pub name: String,
    /// The file's `title`, or its name when it has none.
    pub title: String,
    /// Its `dim`, when the file states one.
    pub dim: Option<u64>,
    #[serde(skip)]
    path: PathBuf,
}

/// The files `kpde serve` offers, by name.
#[derive(Clone, Debug, Default)]
pub struct Gallery {
    entries: BTreeMap<String, Entry>,
    /// What was left out and why (a name given twice, a symlink out of its folder).
    pub skipped: Vec<String>,
}

/// A gallery path that cannot be served.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {message}")]
pub struct GalleryError {
    /// The path as given.
    pub path: String,
    /// What is wrong.
    pub message: String,
}

impl Gallery {
    /// The files named in `paths` and the `.kpde` files directly inside the folders named
    /// there. A file inside a folder whose real path (symlinks resolved) is outside that
    /// folder is skipped; of two files with one name the first is kept.
    pub fn new(paths: &[PathBuf]) -> Result<Gallery, GalleryError> {
        let mut g = Gallery::default();
        for p in paths {
            let err = |message: String| GalleryError {
                path: p.display().to_string(),
                message,
            };
            let meta = std::fs::metadata(p).map_err(|e| err(format!("{e}; expected a problem file or a folder")))?;
            if meta.is_dir() {
                let root = p.canonicalize().map_err(|e| err(e.to_string()))?;
                let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                    .map_err(|e| err(e.to_string()))?
                    .filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|f| f.extension().is_some_and(|x| x == "kpde"))
                    .collect();
                files.sort();
                for f in files {
                    match f.canonicalize() {
                        Ok(real) if real.starts_with(&root) && real.is_file() => g.add(&f, real),
                        Ok(real) => g.skipped.push(format!(
                            "{}: its real path {} is outside {}; not served",
                            f.display(),
                            real.display(),
                            root.display()
                        )),
                        Err(e) => g.skipped.push(format!("{}: {e}; not served", f.display())),
                    }
                }
            } else {
                let real = p.canonicalize().map_err(|e| err(e.to_string()))?;
                g.add(p, real);
            }
        }
        Ok(g)
    }

    fn add(&mut self, given: &Path, real: PathBuf) {
        let Some(name) = given.file_name().map(|n| n.to_string_lossy().into_owned()) else {
            return;
        };
        if self.entries.contains_key(&name) {
            self.skipped.push(format!(
                "{}: another file is served as {name}; not served",
                given.display()
            ));
            return;
        }
        let text = std::fs::read_to_string(&real).unwrap_or_default();
        let table: Option<toml::Table> = toml::from_str(&text).ok();
        let title = table
            .as_ref()
            .and_then(|t| t.get("title"))
            .and_then(|v| v.as_str())
            .map(str::to_string)
            .unwrap_or_else(|| name.clone());
        let dim = table
            .as_ref()
            .and_then(|t| t.get("dim"))
            .and_then(|v| v.as_integer())
            .and_then(|d| u64::try_from(d).ok());
        self.entries.insert(
            name.clone(),
            Entry {
                name,
                title,
                dim,
                path: real,
            },
        );
    }

    /// The entries, by name.
    pub fn list(&self) -> Vec<Entry> {
        self.entries.values().cloned().collect()
    }

    /// The text of the entry called `name` (read now), or None for a name not in the table.
    pub fn text(&self, name: &str) -> Option<std::io::Result<String>> {
        self.entries.get(name).map(|e| std::fs::read_to_string(&e.path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_file_names_and_nothing_else_is_reachable() {
        let dir = tempfile::tempdir().unwrap();
        let served = dir.path().join("served");
        std::fs::create_dir(&served).unwrap();
        std::fs::write(served.join("a.kpde"), "title = \"A\"\ndim = 2\n").unwrap();
        std::fs::write(served.join("notes.txt"), "not a problem").unwrap();
        std::fs::write(dir.path().join("secret.kpde"), "title = \"secret\"").unwrap();
        #[cfg(unix)]
        std::os::unix::fs::symlink(dir.path().join("secret.kpde"), served.join("out.kpde")).unwrap();
        let g = Gallery::new(std::slice::from_ref(&served)).unwrap();
        let names: Vec<String> = g.list().into_iter().map(|e| e.name).collect();
        assert_eq!(names, ["a.kpde"]);
        assert_eq!(g.list()[0].title, "A");
        assert_eq!(g.list()[0].dim, Some(2));
        assert!(g.text("a.kpde").unwrap().unwrap().contains("title"));
        for bad in [
            "../secret.kpde",
            "out.kpde",
            "notes.txt",
            "/etc/passwd",
            "served/a.kpde",
            "",
        ] {
            assert!(g.text(bad).is_none(), "{bad}");
        }
        #[cfg(unix)]
        assert!(g.skipped.iter().any(|s| s.contains("outside")), "{:?}", g.skipped);
        assert!(Gallery::new(&[dir.path().join("missing")]).is_err());
    }
}
