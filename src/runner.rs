//! The former home of app building and running, kept so that `botlab::runner::...` paths keep
//! working: everything now lives in [`crate::app`].

pub use crate::app::*;
