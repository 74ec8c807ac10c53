//! An image as cameras give it: 8-bit RGB, row by row, no padding.

use crate::code::Rgb;

/// An RGB image, `width * height * 3` bytes, the top row first.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Image {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

/// Why bytes are no image.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    #[error("an image of {width} x {height} needs {need} bytes, not {got}")]
    Size {
        width: u32,
        height: u32,
        need: usize,
        got: usize,
    },
    #[error("an image must have pixels (got {width} x {height})")]
    Empty { width: u32, height: u32 },
}

impl Image {
    /// An image of one colour.
    pub fn filled(width: u32, height: u32, colour: Rgb) -> Image {
        let n = width as usize * height as usize;
        Image {
            width,
            height,
            data: colour.repeat(n),
        }
    }

    /// `data` as an image of `width x height`, if it is one.
    pub fn from_rgb(width: u32, height: u32, data: Vec<u8>) -> Result<Image, ImageError> {
        if width == 0 || height == 0 {
            return Err(ImageError::Empty { width, height });
        }
        let need = width as usize * height as usize * 3;
        if data.len() != need {
            return Err(ImageError::Size {
                width,
                height,
                need,
                got: data.len(),
            });
        }
        Ok(Image {
            width,
            height,
            data,
        })
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// The bytes, RGB, row by row.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    pub(crate) fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }
}
