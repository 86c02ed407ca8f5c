//! The recorder's heartbeat: what it has written, what it lost, whether it can still write
//! (fault catalogue row 24; the supervisor's recording policy reads it).

use crate::Header;

/// Streams the recorder counts separately, at most this many.
pub const MAX_RECORDED_STREAMS: usize = 16;

/// Bits of [`RecorderStatus::flags`].
pub mod recorder_flag_bits {
    /// A file is open and samples are being written to it.
    pub const RECORDING: u32 = 1 << 0;
    /// Writing failed (disk full, I/O error): samples are being lost.
    pub const WRITE_ERROR: u32 = 1 << 1;
    /// The queue between receiving and writing overflowed: samples were dropped.
    pub const QUEUE_OVERFLOW: u32 = 1 << 2;
}

/// Published by the recorder about every 100 ms of wall-clock time.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C)]
pub struct RecorderStatus {
    /// `t_ns` is the newest cycle time (from the recorded samples' headers) that has been
    /// written to the file, so the supervisor can judge in its own time base whether the
    /// recorder keeps up; 0 before the first sample is written.
    pub header: Header,
    /// [`recorder_flag_bits`].
    pub flags: u32,
    /// Number of valid entries in the per-stream arrays.
    pub n_streams: u32,
    /// Samples received per stream since the recorder started.
    pub received: [u64; MAX_RECORDED_STREAMS],
    /// Sequence gaps (samples missing between two received ones) per stream.
    pub gaps: [u64; MAX_RECORDED_STREAMS],
    /// Samples received but not written (queue overflow or write error), all streams.
    pub dropped: u64,
    /// Bytes on disk of the file being written, as of its last sealed segment (updated at
    /// every seal; 0 before the first).
    pub bytes_written: u64,
}
crate::wire::wire_type!(RecorderStatus = "exo::RecorderStatus" {
    header,
    flags,
    n_streams,
    received,
    gaps,
    dropped,
    bytes_written
});

const _: () =
    assert!(core::mem::size_of::<RecorderStatus>() == crate::HEADER_BYTES + 8 + 128 * 2 + 16);

impl Default for RecorderStatus {
    /// No stream, nothing written.
    fn default() -> Self {
        Self {
            header: Header::default(),
            flags: 0,
            n_streams: 0,
            received: [0; MAX_RECORDED_STREAMS],
            gaps: [0; MAX_RECORDED_STREAMS],
            dropped: 0,
            bytes_written: 0,
        }
    }
}
