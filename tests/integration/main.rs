//! One integration-test binary (links once): physics checked against truth.

mod gravity;
mod neighbours;
