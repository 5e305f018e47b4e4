//! radlab-store (under construction)
