//! Detection AP and tracking metrics (HOTA, CLEAR, Identity) with TrackEval's
//! conventions (module under construction).

pub mod assignment;
