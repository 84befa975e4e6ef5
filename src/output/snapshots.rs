//! Snapshots of a run: CSV (1-D and 2-D), VTK image data `.vti` with a `.pvd` time series
//! (2-D and 3-D, for ParaView), PNG pictures (1-D curves, 2-D heat maps) and the error
//! against time. Every file is written atomically.

use crate::files::write_atomic_parts;
pub use crate::files::VtkEncoding;
use crate::grid::Grid;
use crate::solve::Observer;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The snapshot schedule saved in a checkpoint is malformed.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error("the checkpoint's snapshot state is malformed")]
pub struct MalformedState;

/// Writes snapshots every `every` in t (and at t = 0 and t_end) into `dir`.
pub struct SnapshotWriter {
    dir: PathBuf,
    grid: Grid,
    every: Option<f64>,
    next: f64,
    index: usize,
    pictures: bool,
    /// (t, file name) of every .vti written.
    vti: Vec<(f64, String)>,
    /// Every file written, in order.
    pub files: Vec<PathBuf>,
    /// (t, max |ρ − \[ρ\]|) after every step.
    pub error_history: Vec<(f64, f64)>,
    /// The first write error, if any (writing stops there; the solve goes on).
    pub error: Option<String>,
    title: String,
    /// Distributed runs: this process's piece of the grid.
    piece: Option<Piece>,
    /// How `.vti` arrays are stored.
    vtk: VtkEncoding,
    /// The file being written in the background, if any: (its path, the writing thread).
    pending: Option<(PathBuf, std::thread::JoinHandle<std::io::Result<()>>)>,
}

impl Drop for SnapshotWriter {
    /// A file still in flight is completed (or fails) before the writer goes, so a run that
    /// ends early leaves no half-written temporary behind a running thread.
    fn drop(&mut self) {
        self.settle();
    }
}

/// A process's share of the snapshots of a distributed run.
struct Piece {
    rank: usize,
    /// (lo, shape) of every process's box, in rank order.
    boxes: Vec<(Vec<usize>, Vec<usize>)>,
}

impl SnapshotWriter {
    /// A writer for `grid` into `dir`; `every = None` writes only t = 0 and t_end.
    pub fn new(dir: &Path, grid: Grid, every: Option<f64>, pictures: bool, title: &str) -> Self {
        SnapshotWriter {
            dir: dir.to_path_buf(),
            grid,
            every,
            next: 0.0,
            index: 0,
            pictures,
            vti: Vec::new(),
            files: Vec::new(),
            error_history: Vec::new(),
            error: None,
            title: title.to_string(),
            piece: None,
            vtk: VtkEncoding::default(),
            pending: None,
        }
    }

    /// Store the `.vti` arrays as `encoding` (binary unless told otherwise).
    pub fn vtk_encoding(mut self, encoding: VtkEncoding) -> Self {
        self.vtk = encoding;
        self
    }

    /// A writer for process `rank` of a distributed run on `global`, whose processes own
    /// the boxes `boxes` ((lo, shape) in rank order). Snapshots then receive this process's
    /// owned values; each process writes `snapshot_KKKK_rankRRRR.vti` (in every dimension)
    /// and rank 0 the `snapshot_KKKK.pvti` master, the `.pvd` series and the error history.
    pub fn pieces(
        dir: &Path,
        global: Grid,
        every: Option<f64>,
        pictures: bool,
        title: &str,
        rank: usize,
        boxes: Vec<(Vec<usize>, Vec<usize>)>,
    ) -> Self {
        let mut w = SnapshotWriter::new(dir, global, every, pictures, title);
        w.piece = Some(Piece { rank, boxes });
        w
    }

    /// Rank 0 of a distributed run, or a single-process writer.
    fn root(&self) -> bool {
        self.piece.as_ref().is_none_or(|p| p.rank == 0)
    }

    /// Write `bytes` to `name` in the background: the solve goes on while the disk takes
    /// them (a 3-D snapshot is hundreds of MB). One file is in flight at a time: the
    /// previous one is waited for first, so files complete in order and at most one
    /// snapshot's bytes are held besides the one being made. The file is listed in
    /// [`files`](Self::files) at once, in the order of the calls; a failed write is the
    /// writer's [`error`](Self::error) once waited for (by the next write, a checkpoint's
    /// [`export_state`](Self::export_state), [`finish`](Self::finish) or the drop).
    fn put(&mut self, name: &str, bytes: Vec<u8>) {
        self.put_parts(name, vec![bytes]);
    }

    /// [`put`](Self::put) of the concatenation of `parts`, written one after another.
    fn put_parts(&mut self, name: &str, parts: Vec<Vec<u8>>) {
        self.settle();
        if self.error.is_some() {
            return;
        }
        let path = self.dir.join(name);
        let target = path.clone();
        let handle = std::thread::spawn(move || write_atomic_parts(&target, &parts));
        self.files.push(path.clone());
        self.pending = Some((path, handle));
    }

    /// Wait for the file in flight, if any; a failure becomes the writer's error (and the
    /// file leaves the list).
    fn settle(&mut self) {
        if let Some((path, handle)) = self.pending.take() {
            let failed = match handle.join() {
                Ok(Ok(())) => None,
                Ok(Err(e)) => Some(e.to_string()),
                Err(_) => Some("the writing thread panicked".to_string()),
            };
            if let Some(e) = failed {
                self.files.retain(|f| f != &path);
                self.error.get_or_insert(format!("{}: {e}", path.display()));
            }
        }
    }

    /// The writer's schedule and history, for a checkpoint (after the file in flight is
    /// complete, so the list of files is).
    pub fn export_state(&mut self) -> serde_json::Value {
        self.settle();
        serde_json::json!({
            "next": self.next.to_bits(),
            "index": self.index,
            "vti": self.vti.iter().map(|(t, f)| (t.to_bits(), f.clone())).collect::<Vec<_>>(),
            "files": self.files.iter().map(|f| f.display().to_string()).collect::<Vec<_>>(),
            "error_history": self.error_history.iter().map(|(t, e)| (t.to_bits(), e.to_bits())).collect::<Vec<_>>(),
        })
    }

    /// Continue the schedule saved by [`export_state`](Self::export_state).
    pub fn restore_state(&mut self, v: &serde_json::Value) -> Result<(), MalformedState> {
        let bad = || MalformedState;
        self.next = f64::from_bits(v["next"].as_u64().ok_or_else(bad)?);
        self.index = v["index"].as_u64().ok_or_else(bad)? as usize;
        let pairs = |key: &str| -> Result<Vec<(u64, serde_json::Value)>, MalformedState> {
            v[key]
                .as_array()
                .ok_or_else(bad)?
                .iter()
                .map(|p| Ok((p[0].as_u64().ok_or_else(bad)?, p[1].clone())))
                .collect()
        };
        self.vti = pairs("vti")?
            .into_iter()
            .map(|(t, f)| Ok((f64::from_bits(t), f.as_str().ok_or_else(bad)?.to_string())))
            .collect::<Result<_, MalformedState>>()?;
        self.error_history = pairs("error_history")?
            .into_iter()
            .map(|(t, e)| Ok((f64::from_bits(t), f64::from_bits(e.as_u64().ok_or_else(bad)?))))
            .collect::<Result<_, MalformedState>>()?;
        self.files = v["files"]
            .as_array()
            .ok_or_else(bad)?
            .iter()
            .map(|f| f.as_str().map(PathBuf::from).ok_or_else(bad))
            .collect::<Result<_, _>>()?;
        Ok(())
    }

    /// Write the `.pvd` series and the error-against-time picture (after the run).
    pub fn finish(&mut self) {
        self.settle();
        if !self.root() {
            return;
        }
        if !self.vti.is_empty() {
            let mut pvd = String::from(
                "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n  <Collection>\n",
            );
            for (t, f) in &self.vti {
                let _ = writeln!(pvd, "    <DataSet timestep=\"{t:e}\" part=\"0\" file=\"{f}\"/>");
            }
            pvd.push_str("  </Collection>\n</VTKFile>\n");
            self.put("snapshots.pvd", pvd.into_bytes());
        }
        if !self.error_history.is_empty() {
            let mut csv = csv::Writer::from_writer(Vec::new());
            csv.write_record(["t", "linf_error"]).expect("writing to memory");
            for (t, e) in &self.error_history {
                csv.write_record([format!("{t:e}"), format!("{e:e}")])
                    .expect("writing to memory");
            }
            self.put("errors.csv", csv.into_inner().expect("writing to memory"));
        }
        self.settle();
        if self.pictures && self.error.is_none() && self.error_history.len() > 1 {
            for name in ["error.png", "error.svg"] {
                let path = self.dir.join(name);
                match super::plot::error_history_png(&path, &self.error_history, &self.title) {
                    Ok(()) => self.files.push(path),
                    Err(e) => self.error = Some(e.to_string()),
                }
            }
        }
    }
}

/// CSV text of a snapshot: coordinates, ρ_i, \[ρ\]_i and, if given, the exact value and
/// \[ρ\] − exact.
pub fn snapshot_csv(grid: &Grid, state: &[f64], recon: &[f64], exact: Option<&[f64]>) -> String {
    snapshot_csv_parts(grid, state, recon, exact).concat()
}

/// [`snapshot_csv`] in pieces ([`super::grid_csv_parts`]), for the file writer.
fn snapshot_csv_parts(grid: &Grid, state: &[f64], recon: &[f64], exact: Option<&[f64]>) -> Vec<String> {
    let error: Option<Vec<f64>> = exact.map(|e| recon.iter().zip(e).map(|(r, x)| r - x).collect());
    let mut columns: Vec<(&str, &[f64])> = vec![("rho_i", state), ("rho_rec", recon)];
    if let (Some(e), Some(err)) = (exact, &error) {
        columns.push(("exact", e));
        columns.push(("error", err));
    }
    super::grid_csv_parts(grid, &columns)
}

/// VTK XML image data of a snapshot in 2-D or 3-D. VTK orders points with x fastest; the
/// grid is row-major with the last axis fastest, so points are reordered.
pub fn snapshot_vti(grid: &Grid, arrays: &[(&str, &[f64])], encoding: VtkEncoding) -> Vec<u8> {
    piece_vti(grid, &vec![0; grid.dim()], grid.shape(), arrays, encoding)
}

/// Pad a multi-index or shape to VTK's three axes.
fn three(v: &[usize], fill: usize) -> [usize; 3] {
    [v[0], *v.get(1).unwrap_or(&fill), *v.get(2).unwrap_or(&fill)]
}

/// Call `each` with the box's values in VTK's order (x fastest); `data` is in the box's
/// row-major order (last axis fastest).
fn vtk_order(dim: usize, n3: [usize; 3], data: &[f64], mut each: impl FnMut(f64)) {
    for k in 0..n3[2] {
        for j in 0..n3[1] {
            for i in 0..n3[0] {
                let idx = match dim {
                    2 => i * n3[1] + j,
                    3 => (i * n3[1] + j) * n3[2] + k,
                    _ => i,
                };
                each(data[idx]);
            }
        }
    }
}

/// VTK XML image data of the box `lo .. lo + shape` of `global` (one process's piece of a
/// distributed run); extents are in global point indices, so pieces fit together under a
/// `.pvti` master ([`pvti`]). `arrays` hold the box's values in its own row-major order.
pub fn piece_vti(
    global: &Grid,
    lo: &[usize],
    shape: &[usize],
    arrays: &[(&str, &[f64])],
    encoding: VtkEncoding,
) -> Vec<u8> {
    let dim = global.dim();
    let n3 = three(shape, 1);
    let whole = whole_extent(global);
    let extent = extent(lo, shape);
    let (o, h) = (origin(global), global.h());
    // Version 1.0 is the one whose readers honour header_type (64-bit array lengths).
    let mut out = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"ImageData\" version=\"1.0\" byte_order=\"LittleEndian\" header_type=\"UInt64\">\n  <ImageData WholeExtent=\"{whole}\" Origin=\"{:e} {:e} {:e}\" Spacing=\"{h:e} {h:e} {h:e}\">\n    <Piece Extent=\"{extent}\">\n      <PointData Scalars=\"{}\">\n",
        o[0], o[1], o[2], arrays[0].0
    );
    let points: usize = n3.iter().product();
    match encoding {
        VtkEncoding::Ascii => {
            for (name, data) in arrays {
                let _ = writeln!(
                    out,
                    "        <DataArray type=\"Float64\" Name=\"{name}\" format=\"ascii\">"
                );
                let mut col = 0;
                vtk_order(dim, n3, data, |v| {
                    if col == 0 {
                        out.push_str("         ");
                    }
                    let _ = write!(out, " {v:e}");
                    col += 1;
                    if col == n3[0] {
                        out.push('\n');
                        col = 0;
                    }
                });
                out.push_str("        </DataArray>\n");
            }
            out.push_str("      </PointData>\n    </Piece>\n  </ImageData>\n</VTKFile>\n");
            out.into_bytes()
        }
        VtkEncoding::Binary => {
            // Each array's block is its byte count (UInt64) and then its values; the
            // offsets count from the byte after the '_' that opens the appended data.
            let block = 8 + 8 * points;
            for (a, (name, _)) in arrays.iter().enumerate() {
                let _ = writeln!(
                    out,
                    "        <DataArray type=\"Float64\" Name=\"{name}\" format=\"appended\" offset=\"{}\"/>",
                    a * block
                );
            }
            out.push_str("      </PointData>\n    </Piece>\n  </ImageData>\n  <AppendedData encoding=\"raw\">\n   _");
            let tail = "\n  </AppendedData>\n</VTKFile>\n";
            let mut bytes = out.into_bytes();
            bytes.reserve(arrays.len() * block + tail.len());
            for (_, data) in arrays {
                bytes.extend_from_slice(&((8 * points) as u64).to_le_bytes());
                vtk_order(dim, n3, data, |v| bytes.extend_from_slice(&v.to_le_bytes()));
            }
            bytes.extend_from_slice(tail.as_bytes());
            bytes
        }
    }
}

/// A VTK extent "i0 i1 j0 j1 k0 k1" of the box `lo .. lo + shape` (inclusive ends).
fn extent(lo: &[usize], shape: &[usize]) -> String {
    let (l3, n3) = (three(lo, 0), three(shape, 1));
    format!(
        "{} {} {} {} {} {}",
        l3[0],
        l3[0] + n3[0] - 1,
        l3[1],
        l3[1] + n3[1] - 1,
        l3[2],
        l3[2] + n3[2] - 1
    )
}

fn whole_extent(global: &Grid) -> String {
    extent(&vec![0; global.dim()], global.shape())
}

fn origin(global: &Grid) -> [f64; 3] {
    let dim = global.dim();
    let mut first = vec![0.0; dim];
    global.point(0, &mut first);
    [
        first[0],
        if dim > 1 { first[1] } else { 0.0 },
        if dim > 2 { first[2] } else { 0.0 },
    ]
}

/// The `.pvti` master of pieces written by [`piece_vti`]: `pieces` are (lo, shape, file
/// name relative to the master), `names` the point-data arrays every piece holds.
pub fn pvti(global: &Grid, pieces: &[(Vec<usize>, Vec<usize>, String)], names: &[&str]) -> String {
    let (o, h) = (origin(global), global.h());
    let mut out = format!(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PImageData\" version=\"0.1\" byte_order=\"LittleEndian\">\n  <PImageData WholeExtent=\"{}\" GhostLevel=\"0\" Origin=\"{:e} {:e} {:e}\" Spacing=\"{h:e} {h:e} {h:e}\">\n    <PPointData Scalars=\"{}\">\n",
        whole_extent(global),
        o[0],
        o[1],
        o[2],
        names[0]
    );
    for name in names {
        let _ = writeln!(out, "      <PDataArray type=\"Float64\" Name=\"{name}\"/>");
    }
    out.push_str("    </PPointData>\n");
    for (lo, shape, file) in pieces {
        let _ = writeln!(out, "    <Piece Extent=\"{}\" Source=\"{file}\"/>", extent(lo, shape));
    }
    out.push_str("  </PImageData>\n</VTKFile>\n");
    out
}

impl SnapshotWriter {
    /// Snapshot `k` of a distributed run: this process's piece, and on rank 0 the master.
    fn write_piece(&mut self, k: usize, t: f64, state: &[f64], recon: &[f64], exact: Option<&[f64]>) {
        let piece = self.piece.as_ref().expect("piece mode");
        let rank = piece.rank;
        let boxes = piece.boxes.clone();
        let (lo, shape) = boxes[rank].clone();
        let err: Option<Vec<f64>> = exact.map(|e| recon.iter().zip(e).map(|(r, x)| r - x).collect());
        let mut arrays: Vec<(&str, &[f64])> = vec![("rho_rec", recon), ("rho_i", state)];
        if let (Some(e), Some(er)) = (exact, err.as_ref()) {
            arrays.push(("exact", e));
            arrays.push(("error", er));
        }
        let name = |r: usize| format!("snapshot_{k:04}_rank{r:04}.vti");
        let bytes = piece_vti(&self.grid, &lo, &shape, &arrays, self.vtk);
        self.put(&name(rank), bytes);
        if rank == 0 {
            let pieces: Vec<(Vec<usize>, Vec<usize>, String)> = boxes
                .iter()
                .enumerate()
                .map(|(r, (l, s))| (l.clone(), s.clone(), name(r)))
                .collect();
            let names: Vec<&str> = arrays.iter().map(|a| a.0).collect();
            let master = format!("snapshot_{k:04}.pvti");
            let text = pvti(&self.grid, &pieces, &names);
            self.put(&master, text.into_bytes());
            self.vti.push((t, master));
        }
    }
}

impl Observer for SnapshotWriter {
    fn step(&mut self, t: f64, _step: u64, _dt: f64, linf_error: Option<f64>) {
        if let Some(e) = linf_error {
            self.error_history.push((t, e));
        }
    }
    fn wants_snapshot(&self, t: f64, last: bool) -> bool {
        last || t >= self.next - 1e-12 * self.next.abs().max(1.0)
    }
    fn needs_reconstruction(&self) -> bool {
        true
    }
    fn snapshot(&mut self, t: f64, _step: u64, state: &[f64], recon: &[f64], exact: Option<&[f64]>) {
        let k = self.index;
        self.index += 1;
        self.next = match self.every {
            Some(e) => (self.next + e).max(t + 0.5 * e),
            None => f64::INFINITY,
        };
        if self.piece.is_some() {
            self.write_piece(k, t, state, recon, exact);
            return;
        }
        let dim = self.grid.dim();
        if dim <= 2 {
            let csv = snapshot_csv_parts(&self.grid, state, recon, exact);
            self.put_parts(
                &format!("snapshot_{k:04}.csv"),
                csv.into_iter().map(String::into_bytes).collect(),
            );
        }
        if dim >= 2 {
            let err: Option<Vec<f64>> = exact.map(|e| recon.iter().zip(e).map(|(r, x)| r - x).collect());
            let mut arrays: Vec<(&str, &[f64])> = vec![("rho_rec", recon), ("rho_i", state)];
            if let (Some(e), Some(er)) = (exact, err.as_ref()) {
                arrays.push(("exact", e));
                arrays.push(("error", er));
            }
            let name = format!("snapshot_{k:04}.vti");
            let bytes = snapshot_vti(&self.grid, &arrays, self.vtk);
            self.put(&name, bytes);
            self.vti.push((t, name));
        }
        if self.pictures && self.error.is_none() {
            let path = self.dir.join(format!("snapshot_{k:04}.png"));
            let title = format!("{}, t = {t:.4}", self.title);
            let r = match dim {
                1 => super::plot::curve_png(&path, &self.grid, recon, exact, &title),
                2 => super::plot::field_png(&path, &self.grid, recon, &title),
                _ => Ok(()),
            };
            match r {
                Ok(()) if dim <= 2 => self.files.push(path),
                Ok(()) => {}
                Err(e) => self.error = Some(e.to_string()),
            }
        }
    }
}
