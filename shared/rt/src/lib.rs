//! Realtime helpers shared by the services and their tests.
pub mod alloc_count;
