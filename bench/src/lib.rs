//! Latency and jitter benchmark of the real-time pipeline. Empty until the bench issue: it will
//! run the multi-process pipeline and report per-cycle percentiles from hdrhistogram.
