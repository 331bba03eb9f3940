//! HDF5 snapshots in the layout of GADGET-4 and SWIFT, written and read without libhdf5 (the
//! pure-Rust `hdf5-pure` crate; deflate and shuffle are standard HDF5 filters, so h5py, yt,
//! pynbody and swiftsimio read the files through libhdf5 itself).
//!
//! | group | content |
//! |---|---|
//! | `/Header` | attributes `NumPart_ThisFile`, `NumPart_Total`, `NumPart_Total_HighWord` (6 entries, GADGET type order), `MassTable` (all zero: masses are per particle), `Time`, `Redshift` (0), `BoxSize` (one edge for open space (0) and for a cube periodic along every axis, as GADGET readers expect; else three, 0 along an open axis), `Dimension`, `NumFilesPerSnapshot` and `ThisFile` (1 and 0; a distributed run writes one file per rank, see [`FileSet`]), `Flag_Entropy_ICs` (0: `InternalEnergy` is u), and treesph's `PeriodicAxes`, `BoxOrigin` and `SmoothingLengthConvention` |
//! | `/Units`, `/InternalCodeUnits` | `Unit length in cgs (U_L)`, `Unit mass in cgs (U_M)`, `Unit time in cgs (U_t)`, `Unit current in cgs (U_I)`, `Unit temperature in cgs (U_T)` (SWIFT's names, and nothing else: swiftsimio reads every attribute there as a unit) |
//! | `/Cosmology` | `Cosmological run` = 0, `Scale-factor` = 1, `Redshift` = 0 |
//! | `/Policy` | which physics were on (`hydro`, `self gravity`, `external gravity`, `sinks`, `cosmological integration`), as SWIFT writes it |
//! | `/Parameters` | the scene, as one JSON string (`treesph scene`) and as one string attribute per leaf (`hydro:courant`, SWIFT's `Section:name` form); GADGET-4's unit names (`UnitLength_in_cm`, `UnitMass_in_g`, `UnitVelocity_in_cm_per_s`); `UnitsDeclared`, whether the scene gave units |
//! | `/HydroScheme` | `Kernel function`, `Smoothing length convention` |
//! | `/PartType0` | gas: `Coordinates`, `Velocities`, `Masses`, `ParticleIDs`, `InternalEnergy`, `Density`, `SmoothingLength`, `Pressure` |
//! | `/PartType1` | collisionless: `Coordinates`, `Velocities`, `Masses`, `ParticleIDs` |
//! | `/PartType5` | sinks: the same plus `AccretionRadius`, `AccretedMass`, `Spin` |
//!
//! Header numbers are stored as arrays (one element for a scalar), as SWIFT stores them; yt
//! and pynbody reduce one-element arrays to scalars. Every dataset carries SWIFT's unit metadata: the exponents `U_L`, `U_M`, `U_t`, `U_I`,
//! `U_T`, `a-scale` and `h-scale` (zero: no cosmology), the conversion factor to CGS, an
//! expression and a description. `SmoothingLength` is the kernel **support radius** h
//! (W = 0 for r ≥ h), stated in the header, the dataset description and `/HydroScheme`.
//!
//! Datasets are chunked (at most 2¹⁶ particles per chunk) and compressed with shuffle and
//! deflate. `Coordinates` are always f64 (as SWIFT writes them); the other fields take the
//! scene's snapshot precision.
//!
//! **The box.** Unlike format 1, HDF5 states the box per axis: `BoxSize` holds the three edges
//! (0 along an open axis) and `PeriodicAxes` which of them wrap, so a slab periodic along y and
//! z only (the Sod tube) is written faithfully. Positions along periodic axes are shifted into
//! `[0, L)` as other codes expect, with treesph's own origin in `BoxOrigin`. A file from another
//! code (no `PeriodicAxes`) is periodic along every axis with a non-zero `BoxSize`, in
//! `[0, BoxSize)`, as GADGET and SWIFT files are.

use crate::{write_atomically, IoError as Error, Precision, Result, Snapshot};
use glam::DVec3;
use hdf5_pure::{AttrValue, FileBuilder};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use treesph_core::{Domain, Kind, Particles};

/// The first eight bytes of every HDF5 file (a file may also start after a user block).
pub const SIGNATURE: [u8; 8] = [0x89, b'H', b'D', b'F', b'\r', b'\n', 0x1a, b'\n'];

/// Largest number of particles in one chunk.
const CHUNK_PARTICLES: usize = 1 << 16;

/// The physical meaning of code units, for `/Units` and each dataset's conversion factors (the
/// scene's `output.units`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct UnitSystem {
    /// One code length in cm.
    pub length_cgs: f64,
    /// One code mass in g.
    pub mass_cgs: f64,
    /// One code time in s.
    pub time_cgs: f64,
}

impl Default for UnitSystem {
    /// Code units declared as CGS (conversion factors 1): what a scene without units gets.
    fn default() -> Self {
        Self { length_cgs: 1.0, mass_cgs: 1.0, time_cgs: 1.0 }
    }
}

/// What a snapshot states besides the particles.
#[derive(Debug, Clone, Default)]
pub struct Metadata {
    /// Simulated time.
    pub time: f64,
    /// Kernel name (`cubic_spline`, `wendland_c4`, …; `none` without hydro).
    pub kernel: String,
    /// Spatial dimension of the run (1, 2 or 3).
    pub dimension: usize,
    /// Units of the code quantities, if the scene declares them (else factors of 1 are
    /// written, and `/Units` says they were not declared).
    pub units: Option<UnitSystem>,
    /// The scene as JSON, written to `/Parameters`.
    pub parameters_json: String,
    /// Float width of every field but `Coordinates`.
    pub precision: Precision,
    /// Which physics the run had on, for `/Policy` (`"hydro"`, `"self gravity"`, …).
    pub policy: Vec<(String, bool)>,
    /// For one file of a snapshot written as several (one per rank of a distributed run, the
    /// GADGET convention): which file this is, of how many, and the particle totals per GADGET
    /// type over all of them. `None`: a single-file snapshot.
    pub file_set: Option<FileSet>,
}

/// One file's place in a snapshot split over several files (`NumFilesPerSnapshot`). The files
/// are named `<base>.<k>.hdf5`, `k = 0..files`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileSet {
    /// This file's index (`ThisFile`).
    pub this_file: usize,
    /// Number of files (`NumFilesPerSnapshot`).
    pub files: usize,
    /// Particles per GADGET type over all files (`NumPart_Total`, `NumPart_Total_HighWord`).
    pub total: [u64; 6],
}

/// The name of file `k` of the snapshot `<base>.<k>.hdf5`.
pub fn file_set_path(base: &Path, k: usize) -> PathBuf {
    let mut name = base.as_os_str().to_os_string();
    name.push(format!(".{k}.hdf5"));
    PathBuf::from(name)
}

/// Unit exponents (length, mass, time) of a field.
#[derive(Clone, Copy)]
struct Dimensions(i32, i32, i32);

const LENGTH: Dimensions = Dimensions(1, 0, 0);
const VELOCITY: Dimensions = Dimensions(1, 0, -1);
const MASS: Dimensions = Dimensions(0, 1, 0);
const NONE: Dimensions = Dimensions(0, 0, 0);
const SPECIFIC_ENERGY: Dimensions = Dimensions(2, 0, -2);
const DENSITY: Dimensions = Dimensions(-3, 1, 0);
const PRESSURE: Dimensions = Dimensions(-1, 1, -2);
const ANGULAR_MOMENTUM: Dimensions = Dimensions(2, 1, -1);

fn unit_attributes(units: &UnitSystem, d: Dimensions, description: &str) -> Vec<(&'static str, AttrValue)> {
    let factor = units.length_cgs.powi(d.0) * units.mass_cgs.powi(d.1) * units.time_cgs.powi(d.2);
    let mut expression = Vec::new();
    for (symbol, e) in [("cm", d.0), ("g", d.1), ("s", d.2)] {
        match e {
            0 => {}
            1 => expression.push(symbol.to_string()),
            e => expression.push(format!("{symbol}^{e}")),
        }
    }
    let expression = if expression.is_empty() { "[ - ] ".to_string() } else { format!("{} ", expression.join(" ")) };
    vec![
        ("U_L exponent", AttrValue::F32Array(vec![d.0 as f32])),
        ("U_M exponent", AttrValue::F32Array(vec![d.1 as f32])),
        ("U_t exponent", AttrValue::F32Array(vec![d.2 as f32])),
        ("U_I exponent", AttrValue::F32Array(vec![0.0])),
        ("U_T exponent", AttrValue::F32Array(vec![0.0])),
        ("a-scale exponent", AttrValue::F32Array(vec![0.0])),
        ("h-scale exponent", AttrValue::F32Array(vec![0.0])),
        ("Conversion factor to CGS (not including cosmological corrections)", AttrValue::F64Array(vec![factor])),
        ("Conversion factor to physical CGS (including cosmological corrections)", AttrValue::F64Array(vec![factor])),
        ("Expression for physical CGS units", AttrValue::String(expression)),
        ("Description", AttrValue::String(description.to_string())),
    ]
}

/// One particle field to write.
enum Field<'a> {
    Scalars(&'a [f64]),
    Vectors(&'a [DVec3]),
    Ids(&'a [u64]),
}

fn add_dataset(
    group: &mut hdf5_pure::GroupBuilder,
    name: &str,
    field: Field<'_>,
    precision: Precision,
    units: &UnitSystem,
    dimensions: Dimensions,
    description: &str,
) {
    let dataset = group.create_dataset(name);
    let (rows, columns) = match field {
        Field::Scalars(v) => {
            match precision {
                Precision::Double => dataset.with_f64_data(v),
                Precision::Single => dataset.with_f32_data(&v.iter().map(|&x| x as f32).collect::<Vec<_>>()),
            };
            (v.len(), 1)
        }
        Field::Vectors(v) => {
            let flat: Vec<f64> = v.iter().flat_map(|x| [x.x, x.y, x.z]).collect();
            match precision {
                Precision::Double => dataset.with_f64_data(&flat),
                Precision::Single => dataset.with_f32_data(&flat.iter().map(|&x| x as f32).collect::<Vec<_>>()),
            };
            (v.len(), 3)
        }
        Field::Ids(v) => {
            dataset.with_u64_data(v);
            (v.len(), 1)
        }
    };
    let chunk_rows = rows.clamp(1, CHUNK_PARTICLES) as u64;
    if columns == 1 {
        dataset.with_shape(&[rows as u64]).with_chunks(&[chunk_rows]);
    } else {
        dataset.with_shape(&[rows as u64, columns as u64]).with_chunks(&[chunk_rows, columns as u64]);
    }
    dataset.with_shuffle().with_deflate(4);
    for (key, value) in unit_attributes(units, dimensions, description) {
        dataset.set_attr(key, value);
    }
}

/// Flattens a JSON object into `section:key` string pairs (SWIFT's parameter-group form).
fn flatten(prefix: &str, value: &serde_json::Value, out: &mut Vec<(String, String)>) {
    match value {
        serde_json::Value::Object(map) => {
            for (k, v) in map {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}:{k}") };
                flatten(&key, v, out);
            }
        }
        serde_json::Value::String(s) => out.push((prefix.to_string(), s.clone())),
        other => out.push((prefix.to_string(), other.to_string())),
    }
}

/// The box `(edges, origin, periodic)` to write: edges 0 along open axes, so that other codes
/// see no box there.
fn box_of(domain: &Domain) -> ([f64; 3], DVec3, [bool; 3]) {
    if !domain.is_periodic() {
        return ([0.0; 3], DVec3::ZERO, [false; 3]);
    }
    let mut edges = [0.0; 3];
    for (axis, edge) in edges.iter_mut().enumerate() {
        if domain.periodic[axis] {
            *edge = domain.length[axis];
        }
    }
    (edges, domain.min, domain.periodic)
}

/// Encodes particles as an HDF5 file image.
pub fn encode(particles: &Particles, meta: &Metadata) -> std::result::Result<Vec<u8>, String> {
    let mut counts = [0u32; 6];
    for kind in Kind::ALL {
        counts[kind.gadget_type()] = particles.count(kind) as u32;
    }
    let (edges, origin, periodic) = box_of(&particles.domain);
    let domain = particles.domain;
    // Along a periodic axis positions are wrapped into the box and shifted to start at 0.
    let positions: Vec<DVec3> = particles
        .positions
        .iter()
        .map(|&x| {
            let w = domain.wrap(x);
            DVec3::new(
                if periodic[0] { w.x - origin.x } else { x.x },
                if periodic[1] { w.y - origin.y } else { x.y },
                if periodic[2] { w.z - origin.z } else { x.z },
            )
        })
        .collect();

    let mut file = FileBuilder::new();
    let mut header = file.create_group("Header");
    let counts_i64: Vec<i64> = counts.iter().map(|&c| c as i64).collect();
    header.set_attr("NumPart_ThisFile", AttrValue::I64Array(counts_i64));
    let (this_file, files, total) = match meta.file_set {
        Some(set) => (set.this_file, set.files, set.total),
        None => (0, 1, counts.map(u64::from)),
    };
    header.set_attr("NumPart_Total", AttrValue::U32Array(total.iter().map(|&t| t as u32).collect()));
    header.set_attr("NumPart_Total_HighWord", AttrValue::U32Array(total.iter().map(|&t| (t >> 32) as u32).collect()));
    header.set_attr("MassTable", AttrValue::F64Array(vec![0.0; 6]));
    header.set_attr("Time", AttrValue::F64Array(vec![meta.time]));
    header.set_attr("Redshift", AttrValue::F64Array(vec![0.0]));
    header.set_attr("Scale-factor", AttrValue::F64Array(vec![1.0]));
    // GADGET readers (yt's and pynbody's) take one BoxSize: a scalar for open space (0) and a
    // cube periodic along every axis; any other box is stated per axis, as SWIFT writes it.
    let cube = periodic == [true; 3] && edges[1] == edges[0] && edges[2] == edges[0];
    if cube || !domain.is_periodic() {
        header.set_attr("BoxSize", AttrValue::F64Array(vec![edges[0]]));
    } else {
        header.set_attr("BoxSize", AttrValue::F64Array(edges.to_vec()));
    }
    header.set_attr("Dimension", AttrValue::I32Array(vec![meta.dimension as i32]));
    header.set_attr("NumFilesPerSnapshot", AttrValue::I32Array(vec![files as i32]));
    header.set_attr("ThisFile", AttrValue::I32Array(vec![this_file as i32]));
    header.set_attr("Flag_Entropy_ICs", AttrValue::I32Array(vec![0]));
    header.set_attr("PeriodicAxes", AttrValue::I32Array(periodic.iter().map(|&p| p as i32).collect()));
    header.set_attr("BoxOrigin", AttrValue::F64Array(vec![origin.x, origin.y, origin.z]));
    // The full box, open axes included, so that treesph reads back the very domain it wrote.
    let length = if domain.is_periodic() { domain.length } else { Domain::open().length };
    header.set_attr("BoxLength", AttrValue::F64Array(vec![length.x, length.y, length.z]));
    header.set_attr(
        "SmoothingLengthConvention",
        AttrValue::String("kernel support radius: W(r, h) = 0 for r >= h".into()),
    );
    header.set_attr("Code", AttrValue::String("treesph".into()));
    file.add_group(header.finish());

    let declared = meta.units.unwrap_or_default();
    // SWIFT writes the same units twice: the output's and the code's internal ones.
    for name in ["Units", "InternalCodeUnits"] {
        let mut units = file.create_group(name);
        units.set_attr("Unit length in cgs (U_L)", AttrValue::F64Array(vec![declared.length_cgs]));
        units.set_attr("Unit mass in cgs (U_M)", AttrValue::F64Array(vec![declared.mass_cgs]));
        units.set_attr("Unit time in cgs (U_t)", AttrValue::F64Array(vec![declared.time_cgs]));
        units.set_attr("Unit current in cgs (U_I)", AttrValue::F64Array(vec![1.0]));
        units.set_attr("Unit temperature in cgs (U_T)", AttrValue::F64Array(vec![1.0]));
        file.add_group(units.finish());
    }

    // Not a cosmological run: no expansion, scale factor 1 (SWIFT's group, read by swiftsimio
    // and pynbody).
    let mut cosmology = file.create_group("Cosmology");
    cosmology.set_attr("Cosmological run", AttrValue::I32Array(vec![0]));
    cosmology.set_attr("Scale-factor", AttrValue::F64Array(vec![1.0]));
    cosmology.set_attr("Redshift", AttrValue::F64Array(vec![0.0]));
    file.add_group(cosmology.finish());

    // Policy: which physics the run had on (SWIFT's group; its presence is also how pynbody
    // recognises the SWIFT layout of /Units and the datasets).
    let mut policy = file.create_group("Policy");
    for (name, on) in &meta.policy {
        policy.set_attr(name, AttrValue::I32(*on as i32));
    }
    policy.set_attr("cosmological integration", AttrValue::I32(0));
    file.add_group(policy.finish());

    let origin_of_units = if meta.units.is_some() {
        "declared by the scene (output.units)"
    } else {
        "code units: the scene declares no units, so the factors are 1 and mean nothing physical"
    };
    let mut parameters = file.create_group("Parameters");
    parameters.set_attr("treesph scene", AttrValue::String(meta.parameters_json.clone()));
    // GADGET-4 keeps its units in the parameters, under these names.
    parameters.set_attr("UnitLength_in_cm", AttrValue::F64(declared.length_cgs));
    parameters.set_attr("UnitMass_in_g", AttrValue::F64(declared.mass_cgs));
    parameters.set_attr("UnitVelocity_in_cm_per_s", AttrValue::F64(declared.length_cgs / declared.time_cgs));
    parameters.set_attr("UnitsDeclared", AttrValue::String(origin_of_units.into()));
    if let Ok(value) = serde_json::from_str::<serde_json::Value>(&meta.parameters_json) {
        let mut pairs = Vec::new();
        flatten("", &value, &mut pairs);
        for (key, value) in pairs {
            parameters.set_attr(&key, AttrValue::String(value));
        }
    }
    file.add_group(parameters.finish());

    let mut scheme = file.create_group("HydroScheme");
    scheme.set_attr("Kernel function", AttrValue::String(meta.kernel.clone()));
    scheme.set_attr("Smoothing length convention", AttrValue::String("kernel support radius".into()));
    file.add_group(scheme.finish());

    let units = declared;
    let p = meta.precision;
    for kind in Kind::ALL {
        let range = particles.range(kind);
        if range.is_empty() {
            continue;
        }
        let mut group = file.create_group(&format!("PartType{}", kind.gadget_type()));
        let r = range.clone();
        add_dataset(
            &mut group,
            "Coordinates",
            Field::Vectors(&positions[r.clone()]),
            Precision::Double,
            &units,
            LENGTH,
            "Co-moving position of the particles",
        );
        add_dataset(
            &mut group,
            "Velocities",
            Field::Vectors(&particles.velocities[r.clone()]),
            p,
            &units,
            VELOCITY,
            "Peculiar velocities of the particles",
        );
        add_dataset(
            &mut group,
            "Masses",
            Field::Scalars(&particles.masses[r.clone()]),
            p,
            &units,
            MASS,
            "Masses of the particles",
        );
        add_dataset(
            &mut group,
            "ParticleIDs",
            Field::Ids(&particles.ids[r.clone()]),
            p,
            &units,
            NONE,
            "Unique IDs of the particles",
        );
        match kind {
            Kind::Gas => {
                if let Some(g) = &particles.gas {
                    add_dataset(
                        &mut group,
                        "InternalEnergy",
                        Field::Scalars(&g.internal_energy),
                        p,
                        &units,
                        SPECIFIC_ENERGY,
                        "Specific internal energy u of the particles",
                    );
                    add_dataset(
                        &mut group,
                        "Density",
                        Field::Scalars(&g.density),
                        p,
                        &units,
                        DENSITY,
                        "Kernel-summed densities of the particles",
                    );
                    add_dataset(
                        &mut group,
                        "SmoothingLength",
                        Field::Scalars(&g.smoothing_length),
                        p,
                        &units,
                        LENGTH,
                        "Smoothing lengths: the kernel support radius h (W = 0 for r >= h)",
                    );
                    add_dataset(
                        &mut group,
                        "Pressure",
                        Field::Scalars(&g.pressure),
                        p,
                        &units,
                        PRESSURE,
                        "Pressures of the particles (equation of state)",
                    );
                }
            }
            Kind::Sink => {
                if let Some(s) = &particles.sinks {
                    add_dataset(
                        &mut group,
                        "AccretionRadius",
                        Field::Scalars(&s.accretion_radius),
                        p,
                        &units,
                        LENGTH,
                        "Accretion radii of the sinks",
                    );
                    add_dataset(
                        &mut group,
                        "AccretedMass",
                        Field::Scalars(&s.accreted_mass),
                        p,
                        &units,
                        MASS,
                        "Mass accreted by the sinks since they formed",
                    );
                    add_dataset(
                        &mut group,
                        "Spin",
                        Field::Vectors(&s.spin),
                        p,
                        &units,
                        ANGULAR_MOMENTUM,
                        "Spin angular momenta of the sinks",
                    );
                }
            }
            Kind::Collisionless => {}
        }
        file.add_group(group.finish());
    }
    file.finish().map_err(|e| format!("HDF5 encoding failed: {e}"))
}

/// Writes an HDF5 snapshot atomically.
pub fn write(path: &Path, particles: &Particles, meta: &Metadata) -> Result<()> {
    let bytes = encode(particles, meta).map_err(|message| Error::Format { path: path.to_path_buf(), message })?;
    write_atomically(path, &bytes)
}

/// True if the file starts with the HDF5 signature.
pub fn is_hdf5(path: &Path) -> Result<bool> {
    use std::io::Read;
    let mut head = [0u8; 8];
    let mut file = std::fs::File::open(path).map_err(|e| Error::os(path, e))?;
    match file.read_exact(&mut head) {
        Ok(()) => Ok(head == SIGNATURE),
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Ok(false),
        Err(e) => Err(Error::os(path, e)),
    }
}

fn format_error(path: &Path, message: impl Into<String>) -> Error {
    Error::Format { path: path.to_path_buf(), message: message.into() }
}

fn numbers(attrs: &HashMap<String, AttrValue>, name: &str) -> Option<Vec<f64>> {
    Some(match attrs.get(name)? {
        AttrValue::F64(v) => vec![*v],
        AttrValue::F32(v) => vec![*v as f64],
        AttrValue::I32(v) => vec![*v as f64],
        AttrValue::I64(v) => vec![*v as f64],
        AttrValue::U32(v) => vec![*v as f64],
        AttrValue::U64(v) => vec![*v as f64],
        AttrValue::F64Array(v) => v.clone(),
        AttrValue::F32Array(v) => v.iter().map(|&x| x as f64).collect(),
        AttrValue::I32Array(v) => v.iter().map(|&x| x as f64).collect(),
        AttrValue::I64Array(v) => v.iter().map(|&x| x as f64).collect(),
        AttrValue::U32Array(v) => v.iter().map(|&x| x as f64).collect(),
        AttrValue::U64Array(v) => v.iter().map(|&x| x as f64).collect(),
        _ => return None,
    })
}

/// Particle counts per kind (gas, collisionless, sinks) from the header alone.
pub fn read_counts(path: &Path) -> Result<[usize; 3]> {
    let file = hdf5_pure::File::open(path).map_err(|e| format_error(path, format!("not a readable HDF5 file: {e}")))?;
    let attrs = header_attributes(&file, path)?;
    let counts = header_counts(&attrs, path)?;
    let c = |k: usize| counts[k] as usize;
    Ok([c(0), c(1) + c(2) + c(3) + c(4), c(5)])
}

/// The `/Header` group's attributes.
fn header_attributes(file: &hdf5_pure::File, path: &Path) -> Result<HashMap<String, AttrValue>> {
    let header = file.group("Header").map_err(|e| format_error(path, format!("no /Header group: {e}")))?;
    header.attrs().map_err(|e| format_error(path, format!("/Header attributes: {e}")))
}

/// Particle counts per GADGET type from the `/Header` attributes.
fn header_counts(attrs: &HashMap<String, AttrValue>, path: &Path) -> Result<[u64; 6]> {
    let this_file = numbers(attrs, "NumPart_ThisFile")
        .ok_or_else(|| format_error(path, "/Header has no NumPart_ThisFile attribute"))?;
    let mut counts = [0u64; 6];
    for (k, c) in counts.iter_mut().enumerate() {
        let v = this_file.get(k).copied().unwrap_or(0.0);
        if !(v >= 0.0 && v.fract() == 0.0) {
            return Err(format_error(path, format!("NumPart_ThisFile[{k}] = {v} is not a count")));
        }
        *c = v as u64;
    }
    Ok(counts)
}

/// Reads an HDF5 snapshot: treesph's own, or a single-file GADGET-4 or SWIFT one. Types 2–4
/// are collisionless, as in the format-1 reader; datasets a file lacks (`Density`,
/// `SmoothingLength`) read as zeros.
///
/// A snapshot split over several files (`NumFilesPerSnapshot` > 1, GADGET's convention, as a
/// distributed run writes it) is read whole from any of its files, `<base>.<k>.hdf5`: the
/// files' particles are joined type by type, in file order.
pub fn read(path: &Path) -> Result<Snapshot> {
    let file = hdf5_pure::File::open(path).map_err(|e| format_error(path, format!("not a readable HDF5 file: {e}")))?;
    let attrs = header_attributes(&file, path)?;
    let files = numbers(&attrs, "NumFilesPerSnapshot").and_then(|f| f.first().copied()).unwrap_or(1.0);
    if files <= 1.0 {
        return read_file(&file, &attrs, path);
    }
    if files.fract() != 0.0 {
        return Err(format_error(path, format!("NumFilesPerSnapshot = {files} is not a count")));
    }
    let this_file = numbers(&attrs, "ThisFile").and_then(|f| f.first().copied()).unwrap_or(0.0);
    let name = path.to_string_lossy();
    let suffix = format!(".{}.hdf5", this_file as usize);
    let Some(base) = name.strip_suffix(&suffix) else {
        return Err(format_error(
            path,
            format!("file {this_file} of a {files}-file snapshot must be named <base>{suffix}"),
        ));
    };
    let total = numbers(&attrs, "NumPart_Total").unwrap_or_default();
    let high = numbers(&attrs, "NumPart_Total_HighWord").unwrap_or_default();
    let mut parts = Vec::with_capacity(files as usize);
    for k in 0..files as usize {
        let part_path = file_set_path(Path::new(base), k);
        let part = hdf5_pure::File::open(&part_path)
            .map_err(|e| format_error(&part_path, format!("not a readable HDF5 file: {e}")))?;
        let part_attrs = header_attributes(&part, &part_path)?;
        parts.push(read_file(&part, &part_attrs, &part_path)?);
    }
    let joined = join_parts(parts);
    for k in 0..6 {
        let expected =
            total.get(k).copied().unwrap_or(0.0) as u64 + ((high.get(k).copied().unwrap_or(0.0) as u64) << 32);
        if u64::from(joined.counts[k]) != expected {
            return Err(format_error(
                path,
                format!(
                    "the {files} files hold {} particles of type {k}, NumPart_Total says {expected}",
                    joined.counts[k]
                ),
            ));
        }
    }
    Ok(joined)
}

/// One file of a snapshot, alone, even if it is one of several (`read` joins them): what a
/// rank of a distributed run reads when the files are shared out between ranks.
pub fn read_single(path: &Path) -> Result<Snapshot> {
    let file = hdf5_pure::File::open(path).map_err(|e| format_error(path, format!("not a readable HDF5 file: {e}")))?;
    let attrs = header_attributes(&file, path)?;
    read_file(&file, &attrs, path)
}

/// The number of files of the snapshot `path` belongs to (`NumFilesPerSnapshot`, 1 if absent).
pub fn files_in_set(path: &Path) -> Result<usize> {
    let file = hdf5_pure::File::open(path).map_err(|e| format_error(path, format!("not a readable HDF5 file: {e}")))?;
    let attrs = header_attributes(&file, path)?;
    let files = numbers(&attrs, "NumFilesPerSnapshot").and_then(|f| f.first().copied()).unwrap_or(1.0);
    Ok(files.max(1.0) as usize)
}

/// The particles of several files of one snapshot, type by type (GADGET order), in file order.
fn join_parts(parts: Vec<Snapshot>) -> Snapshot {
    let mut joined = Snapshot {
        counts: [0; 6],
        positions: Vec::new(),
        velocities: Vec::new(),
        ids: Vec::new(),
        masses: Vec::new(),
        gas: None,
        sink_accretion_radius: Vec::new(),
        ..parts[0].clone()
    };
    for k in 0..6 {
        for part in &parts {
            let start: usize = part.counts[..k].iter().map(|&c| c as usize).sum();
            let range = start..start + part.counts[k] as usize;
            joined.positions.extend_from_slice(&part.positions[range.clone()]);
            joined.velocities.extend_from_slice(&part.velocities[range.clone()]);
            joined.ids.extend_from_slice(&part.ids[range.clone()]);
            joined.masses.extend_from_slice(&part.masses[range]);
            joined.counts[k] += part.counts[k];
            if k == 0 {
                if let Some((u, rho, h)) = &part.gas {
                    let gas = joined.gas.get_or_insert_with(Default::default);
                    gas.0.extend_from_slice(u);
                    gas.1.extend_from_slice(rho);
                    gas.2.extend_from_slice(h);
                }
            }
            if k == 5 {
                joined.sink_accretion_radius.extend_from_slice(&part.sink_accretion_radius);
            }
        }
    }
    joined
}

/// One file's particles.
fn read_file(file: &hdf5_pure::File, attrs: &HashMap<String, AttrValue>, path: &Path) -> Result<Snapshot> {
    let attrs = attrs.clone();
    let counts = header_counts(&attrs, path)?;
    let time = numbers(&attrs, "Time").and_then(|v| v.first().copied()).unwrap_or(0.0);
    let mass_table = numbers(&attrs, "MassTable").unwrap_or_else(|| vec![0.0; 6]);
    let box_size = numbers(&attrs, "BoxSize").unwrap_or_default();
    let edges = match box_size.as_slice() {
        [] => [0.0; 3],
        [l] => [*l; 3],
        [x, y, z, ..] => [*x, *y, *z],
        _ => return Err(format_error(path, "BoxSize must hold one or three edges")),
    };
    if edges.iter().any(|l| !(l.is_finite() && *l >= 0.0)) {
        return Err(format_error(path, format!("BoxSize {edges:?} is not a length")));
    }
    let periodic = match numbers(&attrs, "PeriodicAxes") {
        Some(p) if p.len() == 3 => [p[0] != 0.0, p[1] != 0.0, p[2] != 0.0],
        Some(_) => return Err(format_error(path, "PeriodicAxes must hold three flags")),
        None => [edges[0] > 0.0, edges[1] > 0.0, edges[2] > 0.0],
    };
    for axis in 0..3 {
        if periodic[axis] && edges[axis] <= 0.0 {
            return Err(format_error(path, format!("axis {axis} is periodic but its BoxSize edge is {}", edges[axis])));
        }
    }
    let origin = match numbers(&attrs, "BoxOrigin") {
        Some(o) if o.len() == 3 => DVec3::new(o[0], o[1], o[2]),
        _ => DVec3::ZERO,
    };
    let box_edges = match numbers(&attrs, "BoxLength") {
        Some(l) if l.len() == 3 => DVec3::new(l[0], l[1], l[2]),
        _ => DVec3::from_array(edges),
    };
    let note = match attrs.get("SmoothingLengthConvention") {
        Some(AttrValue::String(s)) | Some(AttrValue::AsciiString(s)) => s.clone(),
        _ => String::new(),
    };

    let n: usize = counts.iter().map(|&c| c as usize).sum();
    let mut snapshot = Snapshot {
        time,
        box_size: edges[0],
        box_edges,
        periodic,
        origin,
        counts: counts.map(|c| c as u32),
        positions: Vec::with_capacity(n),
        velocities: Vec::with_capacity(n),
        ids: Vec::with_capacity(n),
        masses: Vec::with_capacity(n),
        gas: None,
        sink_accretion_radius: Vec::new(),
        note,
    };
    // GADGET order: type 0, then 1–4 (collisionless), then 5.
    for (k, &count) in counts.iter().enumerate() {
        let count = count as usize;
        if count == 0 {
            continue;
        }
        let group_name = format!("PartType{k}");
        let read_floats = |name: &str, width: usize| -> Result<Option<Vec<f64>>> {
            let Ok(dataset) = file.dataset(&format!("{group_name}/{name}")) else {
                return Ok(None);
            };
            let values = dataset.read_f64().map_err(|e| format_error(path, format!("{group_name}/{name}: {e}")))?;
            if values.len() != width * count {
                return Err(format_error(
                    path,
                    format!("{group_name}/{name} holds {} values for {count} particles", values.len()),
                ));
            }
            Ok(Some(values))
        };
        let required = |name: &str, width: usize| -> Result<Vec<f64>> {
            read_floats(name, width)?.ok_or_else(|| format_error(path, format!("{group_name} has no {name} dataset")))
        };
        let vectors = |v: Vec<f64>| v.chunks_exact(3).map(|c| DVec3::new(c[0], c[1], c[2])).collect::<Vec<_>>();
        let mut positions = vectors(required("Coordinates", 3)?);
        for x in &mut positions {
            for axis in 0..3 {
                if periodic[axis] {
                    x[axis] += origin[axis];
                }
            }
        }
        snapshot.positions.extend(positions);
        snapshot.velocities.extend(vectors(required("Velocities", 3)?));
        match read_floats("Masses", 1)? {
            Some(m) => snapshot.masses.extend(m),
            None => snapshot.masses.extend(std::iter::repeat_n(mass_table.get(k).copied().unwrap_or(0.0), count)),
        }
        let ids = match file.dataset(&format!("{group_name}/ParticleIDs")) {
            Ok(d) => d.read_u64().map_err(|e| format_error(path, format!("{group_name}/ParticleIDs: {e}")))?,
            Err(_) => (snapshot.ids.len() as u64..(snapshot.ids.len() + count) as u64).collect(),
        };
        if ids.len() != count {
            return Err(format_error(
                path,
                format!("{group_name}/ParticleIDs holds {} ids for {count} particles", ids.len()),
            ));
        }
        snapshot.ids.extend(ids);
        if k == 0 {
            let u = required("InternalEnergy", 1)?;
            let rho = read_floats("Density", 1)?.unwrap_or_else(|| vec![0.0; count]);
            let h = read_floats("SmoothingLength", 1)?.unwrap_or_else(|| vec![0.0; count]);
            snapshot.gas = Some((u, rho, h));
        }
        if k == 5 {
            snapshot.sink_accretion_radius = read_floats("AccretionRadius", 1)?.unwrap_or_else(|| vec![0.0; count]);
        }
    }
    Ok(snapshot)
}
