//! Software rendering: an RGB canvas with the few primitives the four envs need, a tiny bitmap
//! font for digits and labels, and a GIF writer. No windowing, no system libraries.

mod canvas;
mod gif_writer;

pub use canvas::{Color, Frame};
pub use gif_writer::{encode_gif, write_gif};
