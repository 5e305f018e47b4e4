//! radlab-workers (under construction)
