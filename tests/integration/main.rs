//! One integration-test binary (links once): physics checked against truth.

mod evrard;
mod gravity;
mod io;
mod neighbours;
mod scenes;
