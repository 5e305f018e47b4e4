//! radlab-server: the HTTP API, the review UI and the `radlab` command line.
//!
//! - [`api`]: axum routes under `/api/v1` and the static viewer.
//! - [`auth`]: tokens and roles on every API route, Host / CORS / content-type checks.
//! - [`error`]: the one mapping from errors to HTTP responses.
//! - [`cli`]: the commands of the `radlab` binary.

pub mod api;
pub mod auth;
pub mod cli;
pub mod error;
