//! What an initial-condition type is, and the macro that turns the list of problem folders in
//! `lib.rs` into the scene's `initial_conditions` choice and the validation suite's list.

use crate::Error;
use treesph_core::FieldError;
use treesph_ics::InitialConditions;

/// One `initial_conditions.type` of a scene: its parameters are the implementing type (serde +
/// schemars, so the scene parser and `treesph scene --explain` come from it), and it knows how
/// to check them, how many particles they make and how to make them.
pub trait InitialConditionsType {
    /// Range and consistency checks. Field paths are absolute (`initial_conditions.spacing`,
    /// or `hydro` when the set-up contradicts the scene's blocks).
    fn validate(&self, context: &Context) -> Result<(), FieldError>;

    /// The particles (gas, every other kind) the parameters will make, without making them
    /// (the fast-failing memory estimate runs before anything is allocated).
    fn estimated_particles(&self, context: &Context) -> Result<(f64, f64), Error>;

    /// Makes the particles: gas first, then collisionless, then sinks.
    fn generate(&self, context: &Context) -> Result<InitialConditions, Error>;
}

/// What an initial-condition type may know of the rest of its scene.
pub struct Context<'a> {
    /// The scene has a hydro block (gas set-ups need one; collisionless ones refuse one).
    pub hydro: bool,
    /// The hydro block's dimensions (3 without hydro).
    pub dimensions: usize,
    /// The adiabatic index of the scene's EOS (the set-ups convert pressure to u with it).
    pub gamma: f64,
    /// The potential energy W of a set of particles, computed as the scene's gravity block
    /// would (direct summation for small samples, the scene's tree beyond); set-ups that scale
    /// a sample to virial equilibrium use it.
    pub potential_energy: &'a dyn Fn(&InitialConditions) -> Result<f64, Error>,
}

impl Context<'_> {
    /// `Ok` if the scene has hydro, else an error naming the `hydro` block.
    pub fn gas_needed(&self, what: &str) -> Result<(), FieldError> {
        if self.hydro {
            Ok(())
        } else {
            Err(FieldError::new("hydro", format!("{what} initial conditions are gas: the scene needs a hydro block")))
        }
    }

    /// `Ok` if a lattice spacing is positive, leaves a few particles across the problem
    /// (`d ≤ limit`) and makes at most 10⁹ particles: 10⁻³ fills a unit volume with 10⁹
    /// particles in 3D, and in d dimensions the same count comes at 10^{−9/d}.
    pub fn spacing(&self, d: f64, limit: f64) -> Result<(), FieldError> {
        let field = "initial_conditions.spacing";
        treesph_core::positive(field, d)?;
        let finest = 10f64.powf(-9.0 / self.dimensions.clamp(1, 3) as f64);
        if d > limit {
            Err(FieldError::new(field, format!("{d} leaves fewer than a few particles across the problem (≤ {limit})")))
        } else if d < finest {
            Err(FieldError::new(field, format!("{d} would make more than 10⁹ particles")))
        } else {
            Ok(())
        }
    }
}

/// `Ok` if a particle count is at least one, else an error naming `field`.
pub fn count(field: &str, n: usize) -> Result<(), FieldError> {
    if n == 0 {
        Err(FieldError::new(field, "must be at least 1"))
    } else {
        Ok(())
    }
}

/// Builds, from one line per problem folder, `pub mod <folder>;`, the scene's
/// [`InitialConditionsSpec`](crate::InitialConditionsSpec) (one variant per listed type, its
/// serde tag the type's name in snake case) with its dispatch to [`InitialConditionsType`],
/// and [`PROBLEMS`](crate::PROBLEMS), the folders with a validation ladder in suite order.
///
/// A line is `folder(TypeA, TypeB) => ladder`: the folder's initial-condition types (none
/// is fine: `sod_1d()` runs `sod`'s) and, optionally, the folder's ladder function.
macro_rules! registry {
    ($( $(#[$doc:meta])* $folder:ident ( $($ic:ident),* ) $(=> $ladder:ident)? ),* $(,)?) => {
        $( $(#[$doc])* pub mod $folder; )*

        /// The scene's `initial_conditions`: one variant per initial-condition type of the
        /// problem folders, chosen by its `type` field (the type's name in snake case).
        #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
        #[serde(tag = "type", rename_all = "snake_case")]
        // Each variant's type documents it, and its doc comment is the schema's description
        // that `treesph scene --explain` prints (a variant doc would replace it).
        #[allow(missing_docs)]
        pub enum InitialConditionsSpec {
            $($( $ic($folder::$ic), )*)*
        }

        impl InitialConditionsSpec {
            /// The chosen type, for its checks and its generator.
            pub fn as_type(&self) -> &dyn InitialConditionsType {
                match self {
                    $($( Self::$ic(parameters) => parameters, )*)*
                }
            }
        }

        /// The problems with a validation ladder, in the order `treesph validate` runs them:
        /// (folder name, ladder).
        pub const PROBLEMS: &[(&str, $crate::suite::Ladder)] = &[
            $($( (stringify!($folder), $folder::$ladder), )?)*
        ];
    };
}
pub(crate) use registry;
