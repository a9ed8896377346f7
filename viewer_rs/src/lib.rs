//! iec-motion's native viewer as a library: the binary (`main.rs`) opens the window or
//! renders offscreen, and the UI tests (`tests/ui.rs`) drive the same `App` with
//! egui_kittest against a real server.

// API v1 only ever adds fields: request literals end in `..Default::default()` so a new
// field never breaks the build, even where every current field is already set.
#![allow(clippy::needless_update)]

pub mod app;
pub mod client;
pub mod error;
pub mod model;
pub mod offscreen;
pub mod render;
pub mod saved;
pub mod trails;

#[allow(clippy::all, clippy::pedantic)]
pub mod pb {
    tonic::include_proto!("iec_motion.v1");
}
