//! The simulated rig's world beyond its devices: the subject whose eye responds to the
//! images (`subject`, what its retina sees in `retina`, how it reads that in `observer`, how it judges an image's depth in `depth_judgement`),
//! subjects drawn from a population (`population`), the eye's motion as the autorefractor
//! films it (`eye_clip`), the family of instruments and subjects that stands
//! for labs we have not seen (`family`), and extraction scored against them (`evaluate`).
//! It sits above `render` and `extract` because it drives both: it films what the subject
//! does and measures what extraction makes of it.

pub mod depth_judgement;
pub mod evaluate;
pub mod eye_clip;
pub mod family;
pub mod observer;
#[cfg(test)]
mod observer_tests;
pub mod population;
pub mod retina;
pub mod subject;
