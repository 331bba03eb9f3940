//! One integration-test binary (links once): physics checked against truth.

mod cost;
mod evrard;
mod foundation;
mod gravity;
mod hard_cases;
mod io;
mod neighbours;
mod ranks;
mod restarts;
mod scenes;
mod sinks;
mod timesteps;
mod validation;
