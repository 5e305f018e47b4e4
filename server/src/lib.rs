//! radlab-server: the HTTP API, the review UI and the `radlab` command line.
//!
//! - [`api`]: axum routes under `/api/v1` and the static viewer.
//! - [`error`]: the one mapping from errors to HTTP responses.
//! - [`cli`]: the commands of the `radlab` binary.

pub mod api;
pub mod cli;
pub mod error;
