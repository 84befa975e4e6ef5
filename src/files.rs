//! Files written safely (atomic replacement, a writability check before long work) and the
//! choice of how VTK snapshots encode their arrays.

use std::io::Write;
use std::path::Path;

/// Write `bytes` to `path` atomically: into a temporary file in the same directory, flushed
/// to disk, then renamed over `path`. A failed write leaves any previous file intact.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_parts(path, &[bytes])
}

/// [`write_atomic`] of the concatenation of `parts`, written one after another (a large
/// text made in parallel pieces need not be joined into one buffer first).
pub fn write_atomic_parts<P: AsRef<[u8]>>(path: &Path, parts: &[P]) -> std::io::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        for part in parts {
            f.write_all(part.as_ref())?;
        }
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Check that `dir` exists or can be created and that files can be written in it (before a
/// solve, so that a long run does not end in an unwritable directory).
pub fn check_writable(dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let probe = dir.join(format!(".kpde-write-test-{}", std::process::id()));
    std::fs::write(&probe, b"")?;
    std::fs::remove_file(&probe)
}

/// The output directory of a study (`kpde sweep`, `kpde bench`): `out`, or
/// `out/<kind>-<file stem>`; checked for writability.
pub fn study_dir(out: Option<&Path>, file: &Path, kind: &str) -> std::io::Result<std::path::PathBuf> {
    let dir = out.map(Path::to_path_buf).unwrap_or_else(|| {
        let stem = file
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        std::path::PathBuf::from(format!("out/{kind}-{stem}"))
    });
    check_writable(&dir)?;
    Ok(dir)
}

/// How the arrays of a `.vti` file are stored (`[output] vtk`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum VtkEncoding {
    /// Raw little-endian f64 in the file's `<AppendedData>` section, each array preceded by
    /// its length in bytes as a UInt64 (VTK's "appended raw" format): 8 bytes a value,
    /// written at memory speed, exact. The default.
    #[default]
    Binary,
    /// Each value as shortest round-trip decimal text inside its `<DataArray>`: about 23
    /// bytes a value and, in 3-D, most of a short run's time; exact as well, and readable
    /// with a text editor.
    Ascii,
}

impl VtkEncoding {
    /// `"binary"` or `"ascii"`.
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "binary" => Some(VtkEncoding::Binary),
            "ascii" => Some(VtkEncoding::Ascii),
            _ => None,
        }
    }
}
