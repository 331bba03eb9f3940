//! # treesph-io
//!
//! Owns what treesph writes to and reads from disk, apart from plots: HDF5 snapshots in the
//! GADGET-4 / SWIFT layout ([`hdf5`]) and GADGET format-1 snapshots ([`gadget`]), both with
//! gas, collisionless and sink particles and both readable as initial conditions ([`read`]
//! tells them apart by the HDF5 signature), and the atomic write every output goes through, so
//! that an interrupted run never leaves a truncated file.
//!
//! It knows the particle store (treesph-core) and nothing else: no scenes, no solvers.
#![warn(missing_docs)]

pub mod gadget;
pub mod hdf5;

pub use gadget::Precision;
use glam::DVec3;
use std::path::{Path, PathBuf};
use treesph_core::Domain;

/// Snapshot file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SnapshotFormat {
    /// HDF5 in the GADGET-4 / SWIFT layout (`.hdf5`), what h5py, yt, pynbody and swiftsimio read.
    #[default]
    Hdf5,
    /// GADGET format 1 (`.gadget`): one cubic periodic box at most, no block names.
    Gadget,
}

impl SnapshotFormat {
    /// File extension.
    pub fn extension(self) -> &'static str {
        match self {
            SnapshotFormat::Hdf5 => "hdf5",
            SnapshotFormat::Gadget => "gadget",
        }
    }
}

/// What a snapshot holds, as read back (either format).
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Simulated time.
    pub time: f64,
    /// Box size along x (0 for open space): format 1's one `BoxSize`.
    pub box_size: f64,
    /// Box edges along each axis (format 1: `BoxSize` along all three).
    pub box_edges: DVec3,
    /// Which axes are periodic.
    pub periodic: [bool; 3],
    /// Origin of the periodic box in the frame of the run that wrote it (from treesph's note or
    /// `BoxOrigin`; zero for other codes' files). Positions are already shifted back by it.
    pub origin: DVec3,
    /// Particle counts per GADGET type.
    pub counts: [u32; 6],
    /// Positions (in type order: gas first).
    pub positions: Vec<DVec3>,
    /// Velocities.
    pub velocities: Vec<DVec3>,
    /// Ids.
    pub ids: Vec<u64>,
    /// Masses.
    pub masses: Vec<f64>,
    /// Gas internal energy, density and smoothing length (support radius), if any gas.
    pub gas: Option<(Vec<f64>, Vec<f64>, Vec<f64>)>,
    /// Accretion radii of the sinks (zero where the file has none: format 1 never has).
    pub sink_accretion_radius: Vec<f64>,
    /// The smoothing-length convention note (format 1: the header padding), if treesph wrote it.
    pub note: String,
}

impl Snapshot {
    /// The domain the file describes: open space if no axis is periodic, else the box
    /// `[origin, origin + edges)` periodic along the flagged axes.
    pub fn domain(&self) -> Domain {
        if self.periodic.iter().any(|&p| p) {
            Domain::periodic_box(self.origin, self.box_edges, self.periodic)
        } else {
            Domain::open()
        }
    }

    /// Particles per kind (gas = type 0, collisionless = types 1–4, sinks = type 5).
    pub fn kind_counts(&self) -> [usize; 3] {
        let c = |k: usize| self.counts[k] as usize;
        [c(0), c(1) + c(2) + c(3) + c(4), c(5)]
    }
}

/// Reads a snapshot in either format (HDF5 if the file starts with the HDF5 signature, else
/// GADGET format 1).
pub fn read(path: &Path) -> Result<Snapshot> {
    if hdf5::is_hdf5(path)? {
        hdf5::read(path)
    } else {
        gadget::read(path)
    }
}

/// Particles per kind (gas, collisionless, sinks) from a snapshot's header alone, in either
/// format: what a run may check before it reads (and allocates) the particles.
pub fn read_counts(path: &Path) -> Result<[usize; 3]> {
    if hdf5::is_hdf5(path)? {
        hdf5::read_counts(path)
    } else {
        gadget::read_counts(path)
    }
}

/// A file could not be read or written, or holds something malformed.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// Reading or writing failed.
    #[error("{path}: {source}")]
    Os {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is malformed.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, with the byte offset where known.
        message: String,
    },
}

/// Result with [`IoError`].
pub type Result<T, E = IoError> = std::result::Result<T, E>;

impl IoError {
    /// An OS error on `path`.
    pub fn os(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        IoError::Os { path: path.into(), source }
    }
}

/// Writes `bytes` to `path` atomically: to a temporary file in the same directory, then a
/// rename, so an interrupted run never leaves a truncated file behind.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, bytes).map_err(|e| IoError::os(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| IoError::os(path, e))
}
