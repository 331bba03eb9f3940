//! GADGET format-1 binary snapshots (Springel 2005, GADGET-2 user guide §6.4).
//!
//! Layout: a sequence of Fortran unformatted records, each `u32 n` + `n` bytes + `u32 n`
//! (little endian):
//!
//! | block | content | per particle |
//! |---|---|---|
//! | HEAD | 256-byte header (below) | |
//! | POS | positions | 3 floats |
//! | VEL | velocities | 3 floats |
//! | ID | particle ids | u32 (u64 if any id ≥ 2³²) |
//! | MASS | masses (header mass table is all zero) | 1 float |
//! | U | specific internal energy, gas only | 1 float |
//! | RHO | density, gas only | 1 float |
//! | HSML | smoothing length = **kernel support radius** h (W = 0 for r ≥ h), gas only | 1 float |
//!
//! "float" is f32 by default, as GADGET readers expect, or f64 on request (readers tell the
//! two apart from the record lengths). Gas particles are type 0, collisionless type 1, sinks
//! type 5, in that order in every block (the store's own kind order). On reading, types 2–4
//! (GADGET's disk, bulge and star particles) are collisionless too and are written back as
//! type 1; format 1 has no block for accretion radii, so sinks read from it have radius 0. The
//! header: `npart[6] i32`, `mass[6] f64`, `time f64`, `redshift f64`, `flag_sfr i32`,
//! `flag_feedback i32`, `npartTotal[6] u32`, `flag_cooling i32`, `num_files i32`,
//! `BoxSize f64`, `Omega0 f64`, `OmegaLambda f64`, `HubbleParam f64`, `flag_stellarage i32`,
//! `flag_metals i32`, `npartTotalHighWord[6] u32`, `flag_entropy_instead_u i32`, then zero
//! padding to 256 bytes. treesph writes the kernel name and `h = support radius` into the
//! padding as ASCII (`treesph h=support kernel=<name>`), which GADGET readers ignore.
//!
//! **The box.** Format 1 has one `BoxSize`: a cube `[0, BoxSize)³` periodic along every axis
//! (0 for open space). A cubic box periodic along all three axes is written so, its positions
//! shifted into `[0, BoxSize)` as other codes expect, with treesph's own origin in the header
//! note (`origin=x,y,z`) so that treesph reads back the original frame. Any other box (a slab
//! periodic along some axes only, unequal edges: the Sod tube, the 2D Sedov plane) cannot be
//! expressed, and writing it is an error ([`expressible_box`]) rather than a file on which
//! other codes would wrap the wrong axes.

use crate::{write_atomically, IoError as Error, Result, Snapshot};
use glam::DVec3;
use std::path::Path;
use treesph_core::{Domain, GasFields, Kind, Particles};

/// Float width of the particle blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub enum Precision {
    /// f32 (GADGET's default).
    #[default]
    #[serde(rename = "float32")]
    Single,
    /// f64.
    #[serde(rename = "float64")]
    Double,
}

const HEADER_BYTES: usize = 256;
/// Where the header padding (after `flag_entropy_instead_u`) starts.
const NOTE_OFFSET: usize = 196;

fn record(out: &mut Vec<u8>, body: &[u8]) {
    let n = body.len() as u32;
    out.extend_from_slice(&n.to_le_bytes());
    out.extend_from_slice(body);
    out.extend_from_slice(&n.to_le_bytes());
}

fn floats(values: impl Iterator<Item = f64>, precision: Precision) -> Vec<u8> {
    let mut b = Vec::new();
    for v in values {
        match precision {
            Precision::Single => b.extend_from_slice(&(v as f32).to_le_bytes()),
            Precision::Double => b.extend_from_slice(&v.to_le_bytes()),
        }
    }
    b
}

fn vectors(values: &[DVec3], precision: Precision) -> Vec<u8> {
    floats(values.iter().flat_map(|v| [v.x, v.y, v.z]), precision)
}

/// The cube `(edge, origin)` that format 1 writes for `domain`: `None` for open space, an
/// error naming the box when it is periodic but not a cube periodic along all three axes.
pub fn expressible_box(domain: &Domain) -> std::result::Result<Option<(f64, DVec3)>, String> {
    if !domain.is_periodic() {
        return Ok(None);
    }
    let l = domain.length;
    let cubic = (l.x - l.y).abs() <= 1e-12 * l.x && (l.x - l.z).abs() <= 1e-12 * l.x;
    if domain.periodic == [true; 3] && cubic {
        return Ok(Some((l.x, domain.min)));
    }
    let axes: Vec<&str> = ["x", "y", "z"].into_iter().zip(domain.periodic).filter(|a| a.1).map(|a| a.0).collect();
    Err(format!(
        "GADGET format 1 stores one cubic periodic box (BoxSize), but this box is {} x {} x {} periodic along {}: \
         other codes would wrap the wrong axes",
        l.x,
        l.y,
        l.z,
        axes.join(", ")
    ))
}

/// Encodes particles as a GADGET format-1 file image; an error if the box cannot be expressed
/// ([`expressible_box`]).
pub fn encode(
    particles: &Particles,
    time: f64,
    kernel_name: &str,
    precision: Precision,
) -> std::result::Result<Vec<u8>, String> {
    let cube = expressible_box(&particles.domain)?;
    let n = particles.len();
    let mut counts = [0u32; 6];
    for kind in Kind::ALL {
        counts[kind.gadget_type()] = particles.count(kind) as u32;
    }

    let mut header = Vec::with_capacity(HEADER_BYTES);
    for c in counts {
        header.extend_from_slice(&(c as i32).to_le_bytes());
    }
    for _ in 0..6 {
        header.extend_from_slice(&0f64.to_le_bytes());
    }
    header.extend_from_slice(&time.to_le_bytes());
    header.extend_from_slice(&0f64.to_le_bytes()); // redshift
    header.extend_from_slice(&0i32.to_le_bytes()); // flag_sfr
    header.extend_from_slice(&0i32.to_le_bytes()); // flag_feedback
    for c in counts {
        header.extend_from_slice(&c.to_le_bytes());
    }
    header.extend_from_slice(&0i32.to_le_bytes()); // flag_cooling
    header.extend_from_slice(&1i32.to_le_bytes()); // num_files
    let box_size = cube.map_or(0.0, |c| c.0);
    let origin = cube.map_or(DVec3::ZERO, |c| c.1);
    for v in [box_size, 0.0, 0.0, 1.0] {
        header.extend_from_slice(&v.to_le_bytes());
    }
    header.extend_from_slice(&0i32.to_le_bytes()); // flag_stellarage
    header.extend_from_slice(&0i32.to_le_bytes()); // flag_metals
    for _ in 0..6 {
        header.extend_from_slice(&0u32.to_le_bytes());
    }
    header.extend_from_slice(&0i32.to_le_bytes()); // flag_entropy_instead_u
    let mut note = format!("treesph h=support kernel={kernel_name}");
    if origin != DVec3::ZERO {
        note.push_str(&format!(" origin={},{},{}", origin.x, origin.y, origin.z));
    }
    if note.len() > HEADER_BYTES - NOTE_OFFSET {
        return Err(format!(
            "the header note `{note}` does not fit the {} bytes of header padding (box origin too long)",
            HEADER_BYTES - NOTE_OFFSET
        ));
    }
    header.extend_from_slice(&note.as_bytes()[..note.len().min(HEADER_BYTES - header.len())]);
    header.resize(HEADER_BYTES, 0);

    let mut out = Vec::with_capacity(n * 64 + 512);
    record(&mut out, &header);
    if cube.is_some() {
        let domain = particles.domain;
        let shifted: Vec<DVec3> = particles.positions.iter().map(|x| domain.wrap(*x) - origin).collect();
        record(&mut out, &vectors(&shifted, precision));
    } else {
        record(&mut out, &vectors(&particles.positions, precision));
    }
    record(&mut out, &vectors(&particles.velocities, precision));
    let wide_ids = particles.ids.iter().any(|&id| id > u32::MAX as u64);
    let mut ids = Vec::with_capacity(n * 8);
    for &id in &particles.ids {
        if wide_ids {
            ids.extend_from_slice(&id.to_le_bytes());
        } else {
            ids.extend_from_slice(&(id as u32).to_le_bytes());
        }
    }
    record(&mut out, &ids);
    record(&mut out, &floats(particles.masses.iter().copied(), precision));
    if let Some(g) = &particles.gas {
        let GasFields { internal_energy, density, smoothing_length, .. } = g;
        record(&mut out, &floats(internal_energy.iter().copied(), precision));
        record(&mut out, &floats(density.iter().copied(), precision));
        record(&mut out, &floats(smoothing_length.iter().copied(), precision));
    }
    Ok(out)
}

/// Writes a snapshot atomically; an error (naming the file) if the box cannot be expressed.
pub fn write(path: &Path, particles: &Particles, time: f64, kernel_name: &str, precision: Precision) -> Result<()> {
    let bytes = encode(particles, time, kernel_name, precision)
        .map_err(|message| Error::Format { path: path.to_path_buf(), message })?;
    write_atomically(path, &bytes)
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
    path: &'a Path,
}

impl<'a> Reader<'a> {
    fn fail(&self, message: String) -> Error {
        Error::Format { path: self.path.to_path_buf(), message: format!("byte {}: {message}", self.at) }
    }

    fn u32_at(&self, at: usize) -> Result<u32> {
        self.bytes
            .get(at..at + 4)
            .map(|b| u32::from_le_bytes(b.try_into().unwrap()))
            .ok_or_else(|| self.fail("file ends inside a record marker".into()))
    }

    fn record(&mut self, name: &str) -> Result<&'a [u8]> {
        let n = self.u32_at(self.at)? as usize;
        let start = self.at + 4;
        let end = start
            .checked_add(n)
            .filter(|&e| e + 4 <= self.bytes.len())
            .ok_or_else(|| self.fail(format!("{name} record of {n} bytes runs past the end of the file")))?;
        let closing = self.u32_at(end)? as usize;
        if closing != n {
            return Err(self.fail(format!("{name} record markers disagree ({n} vs {closing})")));
        }
        self.at = end + 4;
        Ok(&self.bytes[start..end])
    }
}

fn decode_floats(body: &[u8], count: usize, name: &str, path: &Path) -> Result<Vec<f64>> {
    if body.len() == 4 * count {
        Ok(body.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect())
    } else if body.len() == 8 * count {
        Ok(body.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect())
    } else {
        Err(Error::Format {
            path: path.to_path_buf(),
            message: format!("{name} block holds {} bytes, not {count} floats", body.len()),
        })
    }
}

fn to_vectors(v: Vec<f64>) -> Vec<DVec3> {
    v.chunks_exact(3).map(|c| DVec3::new(c[0], c[1], c[2])).collect()
}

/// Particles per kind (gas, collisionless, sinks) in a GADGET format-1 file, from its header
/// alone: what a run may check before it reads (and allocates) the particles.
pub fn read_counts(path: &Path) -> Result<[usize; 3]> {
    use std::io::Read;
    let mut head = [0u8; 4 + 24];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut head)).map_err(|e| Error::os(path, e))?;
    if u32::from_le_bytes(head[..4].try_into().unwrap()) as usize != HEADER_BYTES {
        return Err(Error::Format { path: path.into(), message: "byte 0: not a GADGET format-1 header record".into() });
    }
    let count = |k: usize| i32::from_le_bytes(head[4 + 4 * k..8 + 4 * k].try_into().unwrap()).max(0) as usize;
    Ok([count(0), count(1) + count(2) + count(3) + count(4), count(5)])
}

/// Reads a GADGET format-1 snapshot (single file; f32 or f64 blocks; u32 or u64 ids). Blocks
/// after MASS are read as gas fields only for the gas particles (type 0).
pub fn read(path: &Path) -> Result<Snapshot> {
    let bytes = std::fs::read(path).map_err(|e| Error::os(path, e))?;
    let mut r = Reader { bytes: &bytes, at: 0, path };
    let header = r.record("header")?;
    if header.len() != HEADER_BYTES {
        return Err(Error::Format {
            path: path.into(),
            message: format!("header record is {} bytes, not 256", header.len()),
        });
    }
    let i32_at = |o: usize| i32::from_le_bytes(header[o..o + 4].try_into().unwrap());
    let f64_at = |o: usize| f64::from_le_bytes(header[o..o + 8].try_into().unwrap());
    let mut counts = [0u32; 6];
    for (k, c) in counts.iter_mut().enumerate() {
        let v = i32_at(4 * k);
        if v < 0 {
            return Err(Error::Format {
                path: path.into(),
                message: format!("negative particle count {v} for type {k}"),
            });
        }
        *c = v as u32;
    }
    let mass_table: Vec<f64> = (0..6).map(|k| f64_at(24 + 8 * k)).collect();
    let time = f64_at(72);
    let box_size = f64_at(128);
    let note_bytes = &header[NOTE_OFFSET..];
    let note =
        String::from_utf8_lossy(&note_bytes[..note_bytes.iter().position(|&b| b == 0).unwrap_or(note_bytes.len())])
            .into_owned();
    let n: usize = counts.iter().map(|&c| c as usize).sum();
    let positions = to_vectors(decode_floats(r.record("POS")?, 3 * n, "POS", path)?);
    let velocities = to_vectors(decode_floats(r.record("VEL")?, 3 * n, "VEL", path)?);
    let id_block = r.record("ID")?;
    let ids: Vec<u64> = if id_block.len() == 4 * n {
        id_block.chunks_exact(4).map(|c| u32::from_le_bytes(c.try_into().unwrap()) as u64).collect()
    } else if id_block.len() == 8 * n {
        id_block.chunks_exact(8).map(|c| u64::from_le_bytes(c.try_into().unwrap())).collect()
    } else {
        return Err(Error::Format {
            path: path.into(),
            message: format!("ID block holds {} bytes for {n} particles", id_block.len()),
        });
    };
    let with_mass_block: usize = (0..6).filter(|&k| mass_table[k] == 0.0).map(|k| counts[k] as usize).sum();
    let block_masses =
        if with_mass_block > 0 { decode_floats(r.record("MASS")?, with_mass_block, "MASS", path)? } else { Vec::new() };
    let mut masses = Vec::with_capacity(n);
    let mut next = block_masses.into_iter();
    for k in 0..6 {
        for _ in 0..counts[k] {
            masses.push(if mass_table[k] == 0.0 { next.next().unwrap_or(0.0) } else { mass_table[k] });
        }
    }
    let n_gas = counts[0] as usize;
    if n_gas > 0 && r.at >= bytes.len() {
        return Err(Error::Format { path: path.into(), message: format!("{n_gas} gas particles but no U block") });
    }
    let gas = if n_gas > 0 {
        let u = decode_floats(r.record("U")?, n_gas, "U", path)?;
        let rho =
            if r.at < bytes.len() { decode_floats(r.record("RHO")?, n_gas, "RHO", path)? } else { vec![0.0; n_gas] };
        let hsml =
            if r.at < bytes.len() { decode_floats(r.record("HSML")?, n_gas, "HSML", path)? } else { vec![0.0; n_gas] };
        Some((u, rho, hsml))
    } else {
        None
    };
    let origin = note
        .split_whitespace()
        .find_map(|w| w.strip_prefix("origin="))
        .and_then(|o| {
            let v: Vec<f64> = o.split(',').filter_map(|c| c.parse().ok()).collect();
            (v.len() == 3).then(|| DVec3::new(v[0], v[1], v[2]))
        })
        .unwrap_or(DVec3::ZERO);
    let mut positions = positions;
    if box_size > 0.0 && origin != DVec3::ZERO {
        positions.iter_mut().for_each(|x| *x += origin);
    }
    if !(box_size.is_finite() && box_size >= 0.0) {
        return Err(Error::Format { path: path.into(), message: format!("BoxSize {box_size} is not a length") });
    }
    let periodic = [box_size > 0.0; 3];
    let sink_accretion_radius = vec![0.0; counts[5] as usize];
    Ok(Snapshot {
        time,
        box_size,
        box_edges: DVec3::splat(box_size),
        periodic,
        origin,
        counts,
        positions,
        velocities,
        ids,
        masses,
        gas,
        sink_accretion_radius,
        note,
    })
}
