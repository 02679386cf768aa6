//! The wire of the multi-process runtime: what crosses a process boundary and
//! how. [`msg`]: the fixed-layout messages, one per direction, validated on
//! receipt; [`ipc`]: the service table (names and limits of every iceoryx2
//! service of a run, from its prefix), ports, purge; [`clock`]: the monotonic
//! clock shared by the processes of a machine; [`process`]: a child's watch on
//! its parent; [`node`]: the node runtime every process of a run is built on
//! (wake-ups, receive-validate-gate-count, latency stamps, node names,
//! liveness).
//!
//! The model types (`shared_types`) travel inside the messages unchanged; this
//! crate turns on their `zero-copy` feature.

pub mod clock;
pub mod ipc;
pub mod msg;
pub mod node;
pub mod process;

pub use clock::monotonic_ns;
