//! Every file format the program reads or writes. Writers go through [`atomic_write`],
//! so a failed run leaves no partial file behind.

mod atomic;
pub mod flight_log;
pub mod image;
pub mod npy;
pub mod trajectory;

pub use atomic::atomic_write;
