//! Belief maps from data: synthetic test maps and the open-vocabulary generator (CLIP over
//! sliding windows of an aerial image).

pub mod openvocab;
pub mod synthetic;
