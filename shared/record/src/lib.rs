//! Recordings as MCAP.
