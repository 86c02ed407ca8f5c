//! exobench: the claim that separate processes over zero-copy shared memory cost almost
//! nothing over a single process, and less than the usual hand-rolled multi-process design,
//! measured on this machine — latency, maximum rate, fault reaction, lockstep speed and cost —
//! with the real stack and two alternatives built from the same step functions.

pub mod chan;
pub mod deployment;
pub mod driver;
pub mod exercise;
pub mod floor;
pub mod hops;
pub mod inproc;
pub mod lockstep;
pub mod observer;
pub mod ports;
pub mod procfs;
pub mod reaction;
pub mod real;
pub mod recorder;
pub mod rt;
pub mod sockets;
pub mod stages;
pub mod stats;
pub mod suite;
pub mod threads;
pub mod uds;
pub mod variant;
pub mod wire;
