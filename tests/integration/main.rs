//! One integration-test binary (links once): physics checked against truth.

mod cost;
mod evrard;
mod gravity;
mod io;
mod neighbours;
mod scenes;
