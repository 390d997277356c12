//! fdls's integration tests, one crate (as ripgrep's `tests/tests.rs`): each
//! test runs the real `fdls` binary on real files, and checks what it wrote
//! with the reference libraries (Pixar's usd-core, scipy, PyAlembic,
//! openjd-cli) through the scripts in `tests/reference/`. Tests that need
//! `../shared/ict-face` are ignored, and say so, when it is absent.

// Tests compare values that fdls must copy exactly (bit for bit).
#![allow(clippy::float_cmp)]

mod util;

mod alembic;
mod architecture;
mod artist_loop;
mod bad_input;
mod farm;
mod learned;
mod optical;
mod rig_reference;
mod solve_cli;
