//! Checkpoints: everything a run needs to continue bit for bit, written between steps.
//!
//! A step boundary holds no integrator state beyond the particles (both integrators rebuild
//! their scratch at each step, and individual steps carry each particle's step in
//! [`Particles::timesteps`]), so a checkpoint is the scene, the particle store with every
//! field (gas, gravity and sink fields, accelerations, steps, Morton order), the clock (time,
//! step), the diagnostics rows and time-step histogram written so far, the work log (its
//! particle-update counter feeds `energy.csv`), and whether the gravity fields hold a previous
//! acceleration for the relative opening criterion.
//!
//! File layout: the magic `TSPHCKPT`, the format version (u32 LE), the scene as JSON (u64 LE
//! length, then the bytes), then the state in postcard (serde; every f64 as its 8 bytes, so
//! nothing is rounded). A file with another magic or version is refused with an error that
//! says so; it is always written through a temporary file and a rename, so a run killed while
//! writing keeps its previous checkpoint.

use crate::error::{Error, Result};
use crate::scene::Scene;
use crate::simulation::SinkRow;
use serde::{Deserialize, Serialize};
use std::path::Path;
use treesph_analysis::diagnostics::Diagnostics;
use treesph_analysis::measures::JeansResolution;
use treesph_core::{Particles, WorkLog};

/// First bytes of every checkpoint.
pub const MAGIC: &[u8; 8] = b"TSPHCKPT";
/// Version of the layout below the magic; bumped whenever the state's fields change.
pub const FORMAT_VERSION: u32 = 5;
/// The checkpoint's file name in a run directory.
pub const FILE_NAME: &str = "checkpoint.treesph";

/// The state of a run between two steps.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct State {
    /// Simulated time.
    pub time: f64,
    /// Steps taken.
    pub step: u64,
    /// The particle store.
    pub particles: Particles,
    /// Rows of `energy.csv` so far.
    pub diagnostics: Vec<Diagnostics>,
    /// Time-step histogram so far (individual steps).
    pub timestep_bins: Vec<(f64, Vec<u64>)>,
    /// Rows of `sinks.csv` so far.
    pub sink_history: Vec<SinkRow>,
    /// Rows of `jeans.csv` so far.
    pub jeans_history: Vec<(f64, JeansResolution)>,
    /// Work log (times and counters).
    pub work: WorkLog,
    /// Whether the gravity fields hold the previous evaluation's acceleration.
    pub has_previous_gravity: bool,
    /// Wall time of the run so far, seconds (the `wall_seconds` column continues from it).
    pub wall_seconds: f64,
    /// Energy removed so far by source terms that changed the particle set.
    pub removed_energy: f64,
}

/// [`State`] by reference, for encoding without copying the particles (serde writes a
/// reference as its value, so it decodes as a [`State`]). The fields must stay in `State`'s
/// order.
#[derive(Serialize)]
pub struct StateRef<'a> {
    /// Simulated time.
    pub time: f64,
    /// Steps taken.
    pub step: u64,
    /// The particle store.
    pub particles: &'a Particles,
    /// Rows of `energy.csv` so far.
    pub diagnostics: &'a [Diagnostics],
    /// Time-step histogram so far.
    pub timestep_bins: &'a [(f64, Vec<u64>)],
    /// Rows of `sinks.csv` so far.
    pub sink_history: &'a [SinkRow],
    /// Rows of `jeans.csv` so far.
    pub jeans_history: &'a [(f64, JeansResolution)],
    /// Work log.
    pub work: &'a WorkLog,
    /// Whether the gravity fields hold a previous acceleration.
    pub has_previous_gravity: bool,
    /// Wall time so far, seconds.
    pub wall_seconds: f64,
    /// Energy removed so far by source terms that changed the particle set.
    pub removed_energy: f64,
}

/// Encodes a checkpoint into `out` (cleared first; its allocation is reused). It decodes as a
/// [`State`] with [`decode`].
pub fn encode_into(scene: &Scene, state: &StateRef<'_>, mut out: Vec<u8>) -> Result<Vec<u8>> {
    let scene_json = serde_json::to_vec(scene).map_err(|e| Error::field("scene", format!("cannot encode: {e}")))?;
    out.clear();
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(scene_json.len() as u64).to_le_bytes());
    out.extend_from_slice(&scene_json);
    postcard::to_extend(state, out).map_err(|e| Error::field("checkpoint", format!("cannot encode: {e}")))
}

/// Decodes a checkpoint read from `path` (named in errors).
pub fn decode(bytes: &[u8], path: &Path) -> Result<(Scene, State)> {
    let fail = |message: String| {
        Error::File(treesph_io::IoError::Format { path: path.to_path_buf(), message: format!("checkpoint: {message}") })
    };
    if bytes.len() < 20 || &bytes[..8] != MAGIC {
        return Err(fail("not a treesph checkpoint (no TSPHCKPT magic)".into()));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if version != FORMAT_VERSION {
        return Err(fail(format!(
            "format version {version}, but this treesph reads version {FORMAT_VERSION}: resume it with the treesph that wrote it"
        )));
    }
    let length = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
    let scene_end = 20usize.checked_add(length).filter(|&e| e <= bytes.len()).ok_or_else(|| {
        fail(format!("the scene of {length} bytes runs past the end of the file ({} bytes): truncated", bytes.len()))
    })?;
    let text = std::str::from_utf8(&bytes[20..scene_end]).map_err(|e| fail(format!("scene is not UTF-8: {e}")))?;
    let scene = Scene::from_json(text, &format!("{} (checkpoint)", path.display()))?;
    let state: State = postcard::from_bytes(&bytes[scene_end..])
        .map_err(|e| fail(format!("state does not decode ({e}): truncated or written by another build")))?;
    if state.particles.validate().is_err() || state.particles.len() != state.particles.positions.len() {
        return Err(fail("particle state is inconsistent".into()));
    }
    Ok((scene, state))
}

/// Writes `bytes` to `path` through a temporary file and a rename. With the environment
/// variable `TREESPH_CHECKPOINT_WRITE_PAUSE_MS` set, the temporary file is written in two
/// halves with that pause between them: the window in which the kill-during-write test
/// stops the process.
pub fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    let pause = std::env::var("TREESPH_CHECKPOINT_WRITE_PAUSE_MS").ok().and_then(|v| v.parse::<u64>().ok());
    let Some(pause) = pause else {
        return crate::error::write_atomically(path, bytes);
    };
    use std::io::Write;
    let tmp = path.with_extension("treesph.tmp");
    let mut file = std::fs::File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let half = bytes.len() / 2;
    file.write_all(&bytes[..half]).and_then(|_| file.flush()).map_err(|e| Error::io(&tmp, e))?;
    std::thread::sleep(std::time::Duration::from_millis(pause));
    file.write_all(&bytes[half..]).map_err(|e| Error::io(&tmp, e))?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}
