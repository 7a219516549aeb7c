//! The offline side of cascade, apart from the stage processes and the supervisor: the
//! deterministic in-process simulator ([`sim`]), the flight's summary ([`summary`]), its files
//! derived from the recording ([`export`], [`csv`], [`plot`]), replay on recorded inputs
//! ([`replay`]) and campaigns over a box of plausible vehicles ([`campaign`]). It runs the very
//! stage libraries the pipeline runs; it opens no channel.

pub mod campaign;
pub mod csv;
pub mod export;
pub mod plot;
pub mod replay;
pub mod sim;
pub mod summary;
