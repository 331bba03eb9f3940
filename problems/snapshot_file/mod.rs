//! Initial conditions read from a snapshot (HDF5 in the GADGET-4 / SWIFT layout, or GADGET
//! format 1): any problem's particles, or another code's.

use crate::{Context, Error, InitialConditionsType};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use treesph_core::FieldError;
use treesph_ics::InitialConditions;

/// Particles read from a snapshot file (gas if it holds type-0 particles).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GadgetFile {
    /// File path (relative to the working directory).
    pub path: PathBuf,
}

impl InitialConditionsType for GadgetFile {
    fn validate(&self, _: &Context) -> Result<(), FieldError> {
        if self.path.as_os_str().is_empty() {
            return Err(FieldError::new("initial_conditions.path", "must name a file"));
        }
        Ok(())
    }

    fn estimated_particles(&self, _: &Context) -> Result<(f64, f64), Error> {
        let [gas, other, sinks] = treesph_io::read_counts(&self.path)?;
        Ok((gas as f64, (other + sinks) as f64))
    }

    fn generate(&self, context: &Context) -> Result<InitialConditions, Error> {
        let snap = treesph_io::read(&self.path)?;
        let [n_gas, _, n_sinks] = snap.kind_counts();
        let domain = snap.domain();
        if (n_gas > 0) != context.hydro {
            let need = if n_gas > 0 { "present" } else { "absent" };
            return Err(FieldError::new(
                "hydro",
                format!("{} holds {n_gas} gas particles: the scene's hydro block must be {need}", self.path.display()),
            )
            .into());
        }
        Ok(InitialConditions {
            positions: snap.positions,
            velocities: snap.velocities,
            masses: snap.masses,
            internal_energy: snap.gas.map(|g| g.0),
            sink_accretion_radius: if snap.sink_accretion_radius.len() == n_sinks {
                snap.sink_accretion_radius
            } else {
                vec![0.0; n_sinks]
            },
            domain,
        })
    }
}
