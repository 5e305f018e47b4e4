//! radlab-workers: the job runner and one adapter per job kind.
//!
//! - [`ingest`]: turn a Boreas / Boreas-RT directory into a stored sequence,
//!   streaming and all-or-nothing.
//! - [`runner`]: claim jobs from the queue, run them off the async runtime,
//!   heartbeat their leases and record the outcome.

pub mod error;
pub mod evaluate;
pub mod ingest;
pub mod pipeline;
pub mod runner;

pub use error::{Error, Result};
