//! Rasters: grey images and depth maps, their decoding with hard limits, integral images,
//! edges with orientation, and the distance transform with nearest-edgel labels.
//!
//! Nothing here does I/O: decoders take bytes.

pub mod decode;
pub mod dt;
pub mod edges;
pub mod integral;
/// COCO run-length encoding of binary masks, as pycocotools' `mask.encode` writes it.
pub mod rle;
pub mod silhouette;

use crate::geometry::Camera;

/// A single-channel grey image, intensities in `[0, 255]`, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Gray {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width × height` intensities, row-major.
    pub data: Vec<f32>,
}

impl Gray {
    /// A constant image.
    pub fn filled(width: usize, height: usize, value: f32) -> Gray {
        Gray {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Intensity at column `x`, row `y`.
    ///
    /// # Panics
    /// If `(x, y)` is outside the image.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// From an 8-bit RGB image, by ITU-R BT.601 luma.
    pub fn from_rgb(rgb: &image::RgbImage) -> Gray {
        let (w, h) = rgb.dimensions();
        let data = rgb
            .pixels()
            .map(|p| 0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32)
            .collect();
        Gray {
            width: w as usize,
            height: h as usize,
            data,
        }
    }
}

/// A depth map in metres, row-major, aligned pixel for pixel with its image.
///
/// Every invalid input value (0, NaN, ±inf, negative, out of the sensor range) is stored as
/// `0.0`, so "missing" is exactly `!(z > 0.0)`; see [`Depth::is_valid`].
#[derive(Clone, Debug, PartialEq)]
pub struct Depth {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `width × height` depths in metres; `0.0` = missing.
    pub data: Vec<f32>,
}

/// Depths outside `[MIN_DEPTH_M, MAX_DEPTH_M]` are treated as missing.
pub const MIN_DEPTH_M: f32 = 0.05;
/// See [`MIN_DEPTH_M`].
pub const MAX_DEPTH_M: f32 = 100.0;

impl Depth {
    /// A depth map from raw metres; every invalid value becomes missing (`0.0`).
    pub fn from_metres(width: usize, height: usize, mut data: Vec<f32>) -> Depth {
        assert_eq!(data.len(), width * height, "depth buffer size");
        for z in &mut data {
            if !Depth::is_valid(*z) {
                *z = 0.0;
            }
        }
        Depth {
            width,
            height,
            data,
        }
    }

    /// A map with no valid depth at all.
    pub fn missing(width: usize, height: usize) -> Depth {
        Depth {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }

    /// Whether a raw value is a usable depth in metres.
    #[inline]
    pub fn is_valid(z: f32) -> bool {
        z.is_finite() && (MIN_DEPTH_M..=MAX_DEPTH_M).contains(&z)
    }

    /// Depth at column `x`, row `y` (`0.0` = missing).
    ///
    /// # Panics
    /// If `(x, y)` is outside the map.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Fraction of pixels with valid depth.
    pub fn valid_fraction(&self) -> f32 {
        if self.data.is_empty() {
            return 0.0;
        }
        self.data.iter().filter(|z| **z > 0.0).count() as f32 / self.data.len() as f32
    }
}

/// One RGB-D observation: what a request or a dataset frame carries into the detector.
#[derive(Clone, Debug)]
pub struct Frame {
    /// The intensity image.
    pub gray: Gray,
    /// The aligned depth map, if any. Its size equals the image's.
    pub depth: Option<Depth>,
    /// Pinhole intrinsics.
    pub camera: Camera,
    /// The colour image the grey one came from, if the door kept it (image detectors of the
    /// `onnx` family read it; without it they see the grey image in three channels).
    pub color: Option<std::sync::Arc<image::RgbImage>>,
}

/// Why a frame could not be assembled.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FrameError {
    /// Depth and image sizes differ.
    #[error("depth is {depth_w}x{depth_h} but image is {image_w}x{image_h}: depth must be aligned pixel for pixel with the image")]
    SizeMismatch {
        /// Image columns.
        image_w: usize,
        /// Image rows.
        image_h: usize,
        /// Depth columns.
        depth_w: usize,
        /// Depth rows.
        depth_h: usize,
    },
}

impl Frame {
    /// A frame after checking that the depth map (if any) matches the image size.
    pub fn new(gray: Gray, depth: Option<Depth>, camera: Camera) -> Result<Frame, FrameError> {
        if let Some(d) = &depth {
            if d.width != gray.width || d.height != gray.height {
                return Err(FrameError::SizeMismatch {
                    image_w: gray.width,
                    image_h: gray.height,
                    depth_w: d.width,
                    depth_h: d.height,
                });
            }
        }
        Ok(Frame {
            gray,
            depth,
            camera,
            color: None,
        })
    }

    /// The frame with its colour image (ignored unless its size is the grey image's).
    pub fn with_color(mut self, rgb: image::RgbImage) -> Frame {
        if rgb.width() as usize == self.gray.width && rgb.height() as usize == self.gray.height {
            self.color = Some(std::sync::Arc::new(rgb));
        }
        self
    }

    /// The frame centred in a canvas `factor` times as wide and as high, the focal length
    /// unchanged: what a wider lens with the same pixels per object sees, every object at the
    /// same pixels relative to the principal point. The canvas outside the frame has no depth,
    /// the frame's mean grey level and its mean colour (each channel's mean, when the frame
    /// has a colour image; the colour image is kept, shifted like the grey). Also returns the offset `(dx, dy)` of the frame in the
    /// canvas, pixels, to map boxes back. A stand-in for another lens in evaluation (issue 26);
    /// `None` when `factor` is not finite or below 1, or the canvas would exceed 2¹⁴ pixels a
    /// side.
    pub fn padded(&self, factor: f32) -> Option<(Frame, (usize, usize))> {
        if !(factor.is_finite() && factor >= 1.0) {
            return None;
        }
        let (w, h) = (self.gray.width, self.gray.height);
        let (nw, nh) = (
            (w as f32 * factor).round() as usize,
            (h as f32 * factor).round() as usize,
        );
        if nw > 1 << 14 || nh > 1 << 14 || w == 0 || h == 0 {
            return None;
        }
        let (dx, dy) = ((nw - w) / 2, (nh - h) / 2);
        let mean = self.gray.data.iter().sum::<f32>() / self.gray.data.len().max(1) as f32;
        let mut grey = vec![mean; nw * nh];
        for (y, row) in self.gray.data.chunks_exact(w).enumerate() {
            grey[(y + dy) * nw + dx..(y + dy) * nw + dx + w].copy_from_slice(row);
        }
        let depth = self.depth.as_ref().map(|d| {
            let mut data = vec![0.0f32; nw * nh];
            for (y, row) in d.data.chunks_exact(d.width.max(1)).enumerate().take(h) {
                let n = row.len().min(w);
                data[(y + dy) * nw + dx..(y + dy) * nw + dx + n].copy_from_slice(&row[..n]);
            }
            Depth {
                width: nw,
                height: nh,
                data,
            }
        });
        let color = self.own_color().map(|rgb| {
            let mut sum = [0u64; 3];
            for p in rgb.pixels() {
                for (s, v) in sum.iter_mut().zip(p.0) {
                    *s += u64::from(v);
                }
            }
            let n = (w * h) as u64;
            let mean = sum.map(|s| ((s + n / 2) / n) as u8);
            let mut canvas = image::RgbImage::from_pixel(nw as u32, nh as u32, image::Rgb(mean));
            image::imageops::replace(&mut canvas, rgb, dx as i64, dy as i64);
            std::sync::Arc::new(canvas)
        });
        let c = self.camera;
        let camera = Camera {
            cx: c.cx + dx as f32,
            cy: c.cy + dy as f32,
            ..c
        };
        Some((
            Frame {
                gray: Gray {
                    width: nw,
                    height: nh,
                    data: grey,
                },
                depth,
                camera,
                color,
            },
            (dx, dy),
        ))
    }

    /// The frame as a camera of `factor` times its resolution would see it: the image
    /// resampled with a triangle (area-like when shrinking) filter (the grey image, and the
    /// colour image when the frame has one), the depth by nearest
    /// neighbour (so that no depth is invented across a jump or a hole's edge, and missing
    /// stays missing), the intrinsics scaled about pixel centres. A stand-in for another
    /// sensor's resolution in evaluation; `None` when `factor` is not finite and positive or
    /// the result would have no pixel.
    pub fn resampled(&self, factor: f32) -> Option<Frame> {
        use image::imageops::{resize, FilterType};
        use image::{ImageBuffer, Luma};
        if !(factor.is_finite() && factor > 0.0) {
            return None;
        }
        let (w, h) = (self.gray.width, self.gray.height);
        let (nw, nh) = (
            (w as f32 * factor).round() as u32,
            (h as f32 * factor).round() as u32,
        );
        if nw == 0 || nh == 0 || w == 0 || h == 0 {
            return None;
        }
        // `image` clamps `f32` samples to [0, 1] when it resizes, so the grey levels go
        // through it scaled to that range.
        let img: ImageBuffer<Luma<f32>, Vec<f32>> = ImageBuffer::from_raw(
            w as u32,
            h as u32,
            self.gray.data.iter().map(|g| g / 255.0).collect(),
        )?;
        let gray = Gray {
            width: nw as usize,
            height: nh as usize,
            data: resize(&img, nw, nh, FilterType::Triangle)
                .into_raw()
                .into_iter()
                .map(|g| g * 255.0)
                .collect(),
        };
        // Depth by nearest neighbour, by hand (metres are not in [0, 1]): the source pixel
        // whose centre is nearest the new pixel's centre.
        let (nwu, nhu) = (nw as usize, nh as usize);
        let src = |i: usize, n: usize, m: usize| {
            (((i as f64 + 0.5) * m as f64 / n as f64) as usize).min(m - 1)
        };
        let depth = self.depth.as_ref().map(|d| {
            // The map's own size (equal to the image's in a frame built by `Frame::new`).
            let (dw, dh) = (d.width.max(1), d.height.max(1));
            let cols: Vec<usize> = (0..nwu).map(|x| src(x, nwu, dw)).collect();
            let mut data = Vec::with_capacity(nwu * nhu);
            for y in 0..nhu {
                let start = src(y, nhu, dh) * d.width;
                match d.data.get(start..start + d.width) {
                    Some(row) => data.extend(cols.iter().map(|&x| row[x])),
                    None => data.extend(std::iter::repeat_n(0.0, nwu)),
                }
            }
            Depth {
                width: nwu,
                height: nhu,
                data,
            }
        });
        // Pixel centres: continuous coordinate u + 0.5 scales by the actual size ratio.
        let (sx, sy) = (nw as f32 / w as f32, nh as f32 / h as f32);
        let c = self.camera;
        let camera = Camera {
            fx: c.fx * sx,
            fy: c.fy * sy,
            cx: (c.cx + 0.5) * sx - 0.5,
            cy: (c.cy + 0.5) * sy - 0.5,
        };
        let color = self
            .own_color()
            .map(|rgb| std::sync::Arc::new(resize(rgb, nw, nh, FilterType::Triangle)));
        Some(Frame {
            gray,
            depth,
            camera,
            color,
        })
    }

    /// The colour image when its size is the grey image's (as [`Frame::with_color`] keeps it).
    fn own_color(&self) -> Option<&image::RgbImage> {
        self.color.as_deref().filter(|c| {
            c.width() as usize == self.gray.width && c.height() as usize == self.gray.height
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn padded_centres_the_frame_with_the_same_focal_length() {
        let f = frame(6, 4);
        let (p, (dx, dy)) = f.padded(2.0).unwrap();
        assert_eq!((p.gray.width, p.gray.height, dx, dy), (12, 8, 3, 2));
        assert_eq!((p.camera.fx, p.camera.fy), (f.camera.fx, f.camera.fy));
        assert_eq!(
            (p.camera.cx, p.camera.cy),
            (f.camera.cx + 3.0, f.camera.cy + 2.0)
        );
        let (d, pd) = (f.depth.as_ref().unwrap(), p.depth.as_ref().unwrap());
        for y in 0..8 {
            for x in 0..12 {
                let inside = (3..9).contains(&x) && (2..6).contains(&y);
                let want = if inside { d.at(x - 3, y - 2) } else { 0.0 };
                assert_eq!(pd.at(x, y), want, "({x}, {y})");
                if inside {
                    assert_eq!(p.gray.at(x, y), f.gray.at(x - 3, y - 2));
                }
            }
        }
        // A pixel of the frame and its copy back-project to the same ray.
        let (a, b) = (
            f.camera.backproject(1.0, 2.0, 1.0),
            p.camera.backproject(4.0, 4.0, 1.0),
        );
        assert_eq!(a, b);
        assert!(f.padded(0.5).is_none() && f.padded(f32::NAN).is_none());
        assert!(f.padded(1e6).is_none());
    }

    fn frame(w: usize, h: usize) -> Frame {
        let gray = Gray {
            width: w,
            height: h,
            data: (0..w * h).map(|k| (k % w) as f32 * 10.0).collect(),
        };
        // Left half at 1 m, right half at 2 m, one column missing.
        let depth = Depth {
            width: w,
            height: h,
            data: (0..w * h)
                .map(|k| match k % w {
                    1 => 0.0,
                    x if x < w / 2 => 1.0,
                    _ => 2.0,
                })
                .collect(),
        };
        Frame::new(
            gray,
            Some(depth),
            Camera {
                fx: 100.0,
                fy: 110.0,
                cx: 7.5,
                cy: 5.5,
            },
        )
        .unwrap()
    }

    #[test]
    fn resampling_scales_the_intrinsics_and_keeps_depth_values() {
        let f = frame(16, 12);
        let r = f.resampled(2.0).unwrap();
        assert_eq!((r.gray.width, r.gray.height), (32, 24));
        let d = r.depth.as_ref().unwrap();
        assert_eq!((d.width, d.height), (32, 24));
        assert_eq!(r.camera.fx, 200.0);
        assert_eq!(r.camera.fy, 220.0);
        // The principal point stays on the same scene ray: the centre of a 16-pixel-wide
        // image (7.5) is the centre of the 32-pixel one (15.5).
        assert_eq!((r.camera.cx, r.camera.cy), (15.5, 11.5));
        // Nearest neighbour: no value that was not there, and both depths and a hole kept.
        assert!(d.data.iter().all(|&z| z == 0.0 || z == 1.0 || z == 2.0));
        for z in [0.0, 1.0, 2.0] {
            assert!(d.data.contains(&z), "{z} lost");
        }
        // Shrinking by half: the grey ramp stays a ramp, within its range.
        let s = f.resampled(0.5).unwrap();
        assert_eq!((s.gray.width, s.gray.height), (8, 6));
        let row = &s.gray.data[..8];
        assert!(row.windows(2).all(|p| p[1] > p[0]), "{row:?}");
        assert!(row.iter().all(|&g| (0.0..=150.0).contains(&g)));
        // Identity at 1, and nothing for a factor that gives no pixel or is not a number.
        let one = f.resampled(1.0).unwrap();
        assert_eq!(one.depth, f.depth);
        assert_eq!(one.camera, f.camera);
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY, 0.01] {
            assert!(f.resampled(bad).is_none(), "{bad}");
        }
        // A depth map smaller than its image (the fields are public, so `Frame::new`'s check
        // can be bypassed): no panic, the image's new size, the map's values or holes.
        let odd = Frame {
            depth: Some(Depth {
                width: 4,
                height: 3,
                data: vec![1.5; 11],
            }),
            ..f.clone()
        };
        let r = odd.resampled(2.0).unwrap();
        let d = r.depth.unwrap();
        assert_eq!((d.width, d.height, d.data.len()), (32, 24, 32 * 24));
        assert!(d.data.iter().all(|&z| z == 0.0 || z == 1.5));
    }

    /// A 4 × 2 colour frame: red on the left half, blue on the right.
    fn colour_frame() -> Frame {
        let rgb = image::RgbImage::from_fn(4, 2, |x, _| {
            if x < 2 {
                image::Rgb([200, 0, 0])
            } else {
                image::Rgb([0, 0, 100])
            }
        });
        Frame::new(Gray::from_rgb(&rgb), None, Camera::kinect_default(4, 2))
            .unwrap()
            .with_color(rgb)
    }

    #[test]
    fn padded_keeps_the_colour_at_the_shifted_pixels_and_the_mean_colour_elsewhere() {
        let f = colour_frame();
        let (p, (dx, dy)) = f.padded(2.0).unwrap();
        assert_eq!((dx, dy), (2, 1));
        let (c, pc) = (f.color.as_ref().unwrap(), p.color.as_ref().unwrap());
        assert_eq!((pc.width(), pc.height()), (8, 4));
        for y in 0..4u32 {
            for x in 0..8u32 {
                let inside = (2..6).contains(&x) && (1..3).contains(&y);
                let want = if inside {
                    *c.get_pixel(x - 2, y - 1)
                } else {
                    image::Rgb([100, 0, 50])
                };
                assert_eq!(*pc.get_pixel(x, y), want, "({x}, {y})");
            }
        }
        // Without colour, none is made up.
        let grey = Frame::new(f.gray.clone(), None, f.camera).unwrap();
        assert!(grey.padded(2.0).unwrap().0.color.is_none());
    }

    #[test]
    fn resampled_keeps_the_colour_at_the_new_size() {
        let f = colour_frame();
        let r = f.resampled(2.0).unwrap();
        let rc = r.color.as_ref().unwrap();
        assert_eq!((rc.width(), rc.height()), (8, 4));
        // Away from the red-blue border the colours are the frame's own.
        assert_eq!(*rc.get_pixel(0, 0), image::Rgb([200, 0, 0]));
        assert_eq!(*rc.get_pixel(7, 3), image::Rgb([0, 0, 100]));
        let s = f.resampled(0.5).unwrap();
        let sc = s.color.as_ref().unwrap();
        assert_eq!((sc.width(), sc.height()), (2, 1));
        let (left, right) = (sc.get_pixel(0, 0).0, sc.get_pixel(1, 0).0);
        assert!(
            left[0] > right[0] && right[2] > left[2],
            "{left:?} {right:?}"
        );
        let grey = Frame::new(f.gray.clone(), None, f.camera).unwrap();
        assert!(grey.resampled(2.0).unwrap().color.is_none());
    }
}
