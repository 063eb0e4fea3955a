//! One file per stage of the data flow, each turning its typed arguments into a call of the
//! library and one line (or table) of output.

pub mod bench;
pub mod eval;
pub mod logs;
pub mod mbrl_loop;
pub mod planning;
pub mod render;
pub mod report;
pub mod sweep;
pub mod traces;
pub mod train;
