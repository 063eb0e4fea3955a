//! One file per stage of the data flow, each turning its typed arguments into a call of the
//! library and one line (or table) of output.

pub(crate) mod bench;
pub(crate) mod eval;
pub(crate) mod logs;
pub(crate) mod mbrl_loop;
pub(crate) mod planning;
pub(crate) mod render;
pub(crate) mod report;
pub(crate) mod sweep;
pub(crate) mod traces;
pub(crate) mod train;
