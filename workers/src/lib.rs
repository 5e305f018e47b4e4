//! radlab-workers: the job runner and one adapter per job kind.
//!
//! Three layers, imports pointing down only (`tests/module_graph.rs`).
//!
//! Bottom:
//! - [`error`]: the crate's error type.
//! - [`params`]: the typed params of every job kind and the stage names.
//! - [`context`]: [`context::JobContext`], what a running job may do
//!   (progress steps, blocking work, reading and writing versions).
//! - [`inputs`]: loading poses and streaming radar scans.
//! - [`pipeline`]: the labelling stages over plain data.
//! - [`diff`]: the difference between two label versions.
//! - [`mcap_io`]: streaming and writing MCAP files; [`mcap_map`]: the topics
//!   map of an MCAP ingest; [`mcap_write`]: a drive folder written as a bag.
//!
//! Stages (one adapter per job kind; load from the store, call core, write):
//! - [`ingest`]: turn a Boreas / Boreas-RT directory into a stored sequence,
//!   streaming and all-or-nothing; [`ingest::mcap`] the same from a ROS 2
//!   MCAP bag.
//! - [`label_stages`]: the `fuse`, `track`, `refine` and `transfer` job kinds.
//! - [`doppler_stages`]: the `ego-doppler`, `doppler` and `track-radar` job kinds.
//! - [`review_queue`]: the `review-queue` job kind.
//! - [`export`]: every export format of a label version, and the
//!   `dataset-build` job.
//! - [`evaluate`]: the `evaluate` job kind.
//! - [`clone`]: the `clone-version` job kind (and `review-copy` stage).
//!
//! Top:
//! - [`stages`]: the registries of job kinds and labelling stages, and the
//!   planning of label runs.
//! - [`runner`]: claim jobs from the queue, heartbeat their leases, run them
//!   and record the outcome (publishing their label versions atomically).
//! - [`scheduler`]: cron and new-detections schedules.

pub mod clone;
pub mod context;
pub mod diff;
pub mod doppler_stages;
pub mod error;
pub mod evaluate;
pub mod export;
pub mod ingest;
pub mod inputs;
pub mod label_stages;
pub mod mcap_io;
pub mod mcap_map;
pub mod mcap_write;
pub mod params;
pub mod pipeline;
pub mod review_queue;
pub mod runner;
pub mod scheduler;
pub mod stages;

pub use error::{Error, Result};
