//! The overlay drawn by `detect --annotate`.

use depthprior::detect::Detection;

/// The image with each detection's box and `class score` label drawn on it.
pub fn overlay(rgb: &image::RgbImage, dets: &[Detection]) -> image::RgbImage {
    let mut img = rgb.clone();
    for d in dets {
        let (x0, y0, x1, y1) = d
            .bbox
            .clamp_to_pixels(img.width() as usize, img.height() as usize);
        let c = image::Rgb([0u8, 255, 0]);
        for x in x0..x1 {
            for t in 0..2 {
                for &y in &[y0 + t, y1.saturating_sub(1 + t)] {
                    if (y as u32) < img.height() {
                        img.put_pixel(x as u32, y as u32, c);
                    }
                }
            }
        }
        for y in y0..y1 {
            for t in 0..2 {
                for &x in &[x0 + t, x1.saturating_sub(1 + t)] {
                    if (x as u32) < img.width() {
                        img.put_pixel(x as u32, y as u32, c);
                    }
                }
            }
        }
    }
    img
}
