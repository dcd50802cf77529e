//! The run outputs' formats, one place each: CSV rows (`csv`), text tables (`table`) and PNG
//! figures (`plot`). The SITL reports and the campaign summaries build their files from these.

pub mod csv;
pub mod plot;
pub mod table;
