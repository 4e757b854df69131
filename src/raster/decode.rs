//! Decoding of uploaded images and depth maps, with hard limits checked before allocation.
//!
//! Every decoder first checks the encoded size against [`Limits::max_bytes`], then reads only the
//! header and checks `width × height` against [`Limits::max_pixels`] before the pixel buffer is
//! allocated. `image`'s own allocation limit is set before decoding as a second guard (it also
//! bounds PNG metadata chunks). A 100000×100000 PNG header is refused after reading 33 bytes.
//!
//! Accepted depth formats, sniffed by magic bytes:
//! - 16-bit single-channel PNG: value × `depth_scale` (default 0.001, ROS 16UC1 millimetres);
//! - TIFF, single channel: 32/64-bit float in metres (ROS 32FC1), or 16-bit unsigned × `depth_scale`;
//! - `.npy`, 2-D, C or Fortran order: float32/float64 metres, or uint16 × `depth_scale`;
//! - PFM, grey (`Pf`): disparity in pixels (requires `baseline_m` and `fx`).
//!
//! Disparity is signalled by the file (PFM always holds disparity) or by the caller giving
//! `baseline_m` (then any format holds disparity). Disparity needs both `fx` and `baseline_m`
//! from the caller, never a default: `z = fx · baseline_m / d`, `d ≤ 0` is missing. Stored
//! values are disparities in pixels as they are: `depth_scale` (metres per unit) does not apply
//! to disparity and is refused with it. Every invalid value becomes missing via
//! [`Depth::from_metres`].

use super::Depth;
use image::{ColorType, DynamicImage, ImageDecoder, ImageFormat, ImageReader};
use std::io::Cursor;

/// Hard limits applied to every decode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Largest accepted `width × height`.
    pub max_pixels: u64,
    /// Largest accepted encoded size in bytes.
    pub max_bytes: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_pixels: 16 * 1024 * 1024,
            max_bytes: 64 * 1024 * 1024,
        }
    }
}

/// How to turn a depth file into metres.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct DepthSpec {
    /// Metres per unit for integer depth (16-bit PNG, uint16 `.npy`). `None` = 0.001 (ROS 16UC1 mm).
    pub depth_scale: Option<f32>,
    /// Stereo baseline in metres: when set, the file holds *disparity* in pixels and
    /// z = fx · baseline / d.
    pub baseline_m: Option<f32>,
    /// Focal length in pixels, needed for disparity: the caller's value, not a default.
    pub fx: Option<f32>,
}

/// Default metres per unit of integer depth (millimetres).
pub const DEFAULT_DEPTH_SCALE: f32 = 0.001;

/// Image formats accepted by [`decode_image`], for error messages.
pub const IMAGE_FORMATS: &str = "PNG, JPEG, PGM/PPM/PBM, TIFF";
/// Depth formats accepted by [`decode_depth`], for error messages.
pub const DEPTH_FORMATS: &str =
    "16-bit single-channel PNG, float32/uint16 single-channel TIFF, 2-D .npy (float32, float64 or uint16), grey PFM (Pf) disparity";

/// Why an upload could not be decoded. Every message names the field and the limit.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    /// The bytes are not in an accepted format.
    #[error("{field}: unsupported format ({got}); accepted: {accepted}")]
    UnsupportedFormat {
        /// `image` or `depth`.
        field: &'static str,
        /// What the bytes look like (`JPEG`, `unknown`, ...).
        got: String,
        /// The accepted formats.
        accepted: &'static str,
    },
    /// The data ends early.
    #[error("{field}: truncated {format}: {detail}")]
    Truncated {
        /// `image` or `depth`.
        field: &'static str,
        /// The container format.
        format: &'static str,
        /// What was missing (with byte counts where known).
        detail: String,
    },
    /// The data is malformed in some other way.
    #[error("{field}: corrupt {format}: {detail}")]
    Corrupt {
        /// `image` or `depth`.
        field: &'static str,
        /// The container format.
        format: &'static str,
        /// The decoder's complaint.
        detail: String,
    },
    /// The header declares more pixels than allowed.
    #[error("{field}: {width}x{height} = {pixels} pixels exceeds the limit of {max_pixels}")]
    TooManyPixels {
        /// `image` or `depth`.
        field: &'static str,
        /// Declared columns.
        width: u64,
        /// Declared rows.
        height: u64,
        /// `width × height` (saturating).
        pixels: u64,
        /// The limit.
        max_pixels: u64,
    },
    /// The decoder needed more memory than the limits allow (e.g. huge metadata).
    #[error("{field}: decoding would exceed the memory limit of {max_alloc} bytes: {detail}")]
    AllocationLimit {
        /// `image` or `depth`.
        field: &'static str,
        /// The allocation budget in bytes.
        max_alloc: u64,
        /// The decoder's message.
        detail: String,
    },
    /// The encoded data is larger than allowed.
    #[error("{field}: {bytes} bytes exceeds the limit of {max_bytes} bytes")]
    BodyTooLarge {
        /// `image` or `depth`.
        field: &'static str,
        /// Encoded size.
        bytes: usize,
        /// The limit.
        max_bytes: usize,
    },
    /// A recognised container holding the wrong kind of data (8-bit or RGB depth, 3-D array, ...).
    #[error("{field}: {message}")]
    BadDepthFormat {
        /// `image` or `depth`.
        field: &'static str,
        /// What is wrong, with what was found.
        message: String,
    },
    /// The image has zero width or height.
    #[error("{field}: empty {width}x{height} raster")]
    Empty {
        /// `image` or `depth`.
        field: &'static str,
        /// Columns.
        width: u64,
        /// Rows.
        height: u64,
    },
    /// A decoding parameter is missing or out of range.
    #[error("{field}: parameter {name} = {} is invalid: {reason}", fmt_opt(.value))]
    BadParameter {
        /// `image` or `depth`.
        field: &'static str,
        /// Parameter name (`depth_scale`, `baseline_m`, `fx`).
        name: &'static str,
        /// Its value (`None` = missing).
        value: Option<f32>,
        /// What is required.
        reason: &'static str,
    },
}

fn fmt_opt(v: &Option<f32>) -> String {
    match v {
        Some(v) => v.to_string(),
        None => "missing".to_string(),
    }
}

impl DecodeError {
    /// Stable snake_case error code for the wire.
    pub fn code(&self) -> &'static str {
        match self {
            DecodeError::UnsupportedFormat { .. } => "unsupported_format",
            DecodeError::Truncated { .. } => "truncated",
            DecodeError::Corrupt { .. } => "corrupt",
            DecodeError::TooManyPixels { .. } => "too_many_pixels",
            DecodeError::AllocationLimit { .. } => "allocation_limit",
            DecodeError::BodyTooLarge { .. } => "body_too_large",
            DecodeError::BadDepthFormat { .. } => "bad_depth_format",
            DecodeError::Empty { .. } => "empty_image",
            DecodeError::BadParameter { .. } => "bad_parameter",
        }
    }

    /// Whether a size limit was hit (HTTP 413 rather than 400).
    pub fn is_limit(&self) -> bool {
        matches!(
            self,
            DecodeError::TooManyPixels { .. }
                | DecodeError::AllocationLimit { .. }
                | DecodeError::BodyTooLarge { .. }
        )
    }

    /// `image` or `depth`.
    pub fn field(&self) -> &'static str {
        match self {
            DecodeError::UnsupportedFormat { field, .. }
            | DecodeError::Truncated { field, .. }
            | DecodeError::Corrupt { field, .. }
            | DecodeError::TooManyPixels { field, .. }
            | DecodeError::AllocationLimit { field, .. }
            | DecodeError::BodyTooLarge { field, .. }
            | DecodeError::BadDepthFormat { field, .. }
            | DecodeError::Empty { field, .. }
            | DecodeError::BadParameter { field, .. } => field,
        }
    }
}

/// Allocation budget handed to `image`: the largest pixel buffer (16-bit RGBA) plus 1 MiB.
fn alloc_budget(limits: &Limits) -> u64 {
    limits.max_pixels.saturating_mul(8).saturating_add(1 << 20)
}

fn check_bytes(field: &'static str, bytes: &[u8], limits: &Limits) -> Result<(), DecodeError> {
    if bytes.len() > limits.max_bytes {
        return Err(DecodeError::BodyTooLarge {
            field,
            bytes: bytes.len(),
            max_bytes: limits.max_bytes,
        });
    }
    Ok(())
}

fn check_dims(field: &'static str, w: u64, h: u64, limits: &Limits) -> Result<(), DecodeError> {
    let pixels = w.saturating_mul(h);
    if pixels > limits.max_pixels {
        return Err(DecodeError::TooManyPixels {
            field,
            width: w,
            height: h,
            pixels,
            max_pixels: limits.max_pixels,
        });
    }
    if pixels == 0 {
        return Err(DecodeError::Empty {
            field,
            width: w,
            height: h,
        });
    }
    Ok(())
}

/// A short name for what the leading bytes look like, for error messages.
fn sniff_name(bytes: &[u8]) -> String {
    let names: [(&[u8], &str); 9] = [
        (b"\x89PNG\r\n\x1a\n", "PNG"),
        (b"\xff\xd8\xff", "JPEG"),
        (b"II*\0", "TIFF"),
        (b"MM\0*", "TIFF"),
        (b"\x93NUMPY", "NPY"),
        (b"GIF8", "GIF"),
        (b"BM", "BMP"),
        (b"RIFF", "RIFF/WebP"),
        (b"PF", "colour PFM"),
    ];
    for (magic, name) in names {
        if bytes.starts_with(magic) {
            return name.to_string();
        }
    }
    if bytes.is_empty() {
        return "empty body".to_string();
    }
    format!("unknown, starts with {:02x?}", &bytes[..bytes.len().min(8)])
}

fn format_name(f: ImageFormat) -> &'static str {
    match f {
        ImageFormat::Png => "PNG",
        ImageFormat::Jpeg => "JPEG",
        ImageFormat::Pnm => "PNM",
        ImageFormat::Tiff => "TIFF",
        _ => "image",
    }
}

/// Map an `image` error onto ours.
fn map_image_err(
    field: &'static str,
    format: &'static str,
    limits: &Limits,
    e: image::ImageError,
) -> DecodeError {
    use image::ImageError as E;
    match e {
        E::Limits(l) => DecodeError::AllocationLimit {
            field,
            max_alloc: alloc_budget(limits),
            detail: l.to_string(),
        },
        E::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            DecodeError::Truncated {
                field,
                format,
                detail: io.to_string(),
            }
        }
        other => {
            let detail = other.to_string();
            let lower = detail.to_ascii_lowercase();
            if lower.contains("eof") || lower.contains("end of") || lower.contains("truncat") {
                DecodeError::Truncated {
                    field,
                    format,
                    detail,
                }
            } else {
                DecodeError::Corrupt {
                    field,
                    format,
                    detail,
                }
            }
        }
    }
}

/// Open `bytes` with `image`, limits set before the header is parsed, and check the declared size.
/// Returns the decoder (header read, no pixel data yet) and its format.
fn open_image<'a>(
    field: &'static str,
    bytes: &'a [u8],
    limits: &Limits,
    accepted: &'static str,
) -> Result<(impl ImageDecoder + 'a, ImageFormat), DecodeError> {
    let mut reader = ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .expect("reading from memory cannot fail");
    let format = match reader.format() {
        Some(f @ (ImageFormat::Png | ImageFormat::Jpeg | ImageFormat::Pnm | ImageFormat::Tiff)) => {
            f
        }
        _ => {
            return Err(DecodeError::UnsupportedFormat {
                field,
                got: sniff_name(bytes),
                accepted,
            })
        }
    };
    let mut il = image::Limits::default();
    // Width/height are checked by us (product against max_pixels) right after the header.
    il.max_image_width = None;
    il.max_image_height = None;
    il.max_alloc = Some(alloc_budget(limits));
    reader.limits(il);
    let decoder = reader
        .into_decoder()
        .map_err(|e| map_image_err(field, format_name(format), limits, e))?;
    let (w, h) = decoder.dimensions();
    check_dims(field, w as u64, h as u64, limits)?;
    Ok((decoder, format))
}

/// Decode an 8-bit image (PNG, JPEG, PGM/PPM, TIFF; grey or colour) to RGB.
///
/// 16-bit images are scaled to 8 bits; alpha is dropped; grey is replicated into R, G and B.
pub fn decode_image(bytes: &[u8], limits: &Limits) -> Result<image::RgbImage, DecodeError> {
    const FIELD: &str = "image";
    check_bytes(FIELD, bytes, limits)?;
    let (decoder, format) = open_image(FIELD, bytes, limits, IMAGE_FORMATS)?;
    let img = DynamicImage::from_decoder(decoder)
        .map_err(|e| map_image_err(FIELD, format_name(format), limits, e))?;
    Ok(img.into_rgb8())
}

/// Decode a depth map (16-bit PNG, 32-bit float TIFF, `.npy`, PFM disparity) to metres.
pub fn decode_depth(bytes: &[u8], spec: &DepthSpec, limits: &Limits) -> Result<Depth, DecodeError> {
    const FIELD: &str = "depth";
    check_bytes(FIELD, bytes, limits)?;
    let positive = |name: &'static str, v: Option<f32>| -> Result<(), DecodeError> {
        match v {
            Some(x) if !(x.is_finite() && x > 0.0) => Err(DecodeError::BadParameter {
                field: FIELD,
                name,
                value: Some(x),
                reason: "must be a finite number > 0",
            }),
            _ => Ok(()),
        }
    };
    positive("depth_scale", spec.depth_scale)?;
    positive("baseline_m", spec.baseline_m)?;
    positive("fx", spec.fx)?;
    let is_pfm = bytes.starts_with(b"Pf") || bytes.starts_with(b"PF");
    let disparity = spec.baseline_m.is_some() || is_pfm;
    let (scale, fb) = if disparity {
        const NEEDS_BOTH: &str = "disparity depth (a PFM file, or baseline_m given) needs both \
                                  fx (pixels) and baseline_m (metres), given explicitly";
        let missing = |name| DecodeError::BadParameter {
            field: FIELD,
            name,
            value: None,
            reason: NEEDS_BOTH,
        };
        let b = spec.baseline_m.ok_or_else(|| missing("baseline_m"))?;
        let fx = spec.fx.ok_or_else(|| missing("fx"))?;
        if spec.depth_scale.is_some() {
            return Err(DecodeError::BadParameter {
                field: FIELD,
                name: "depth_scale",
                value: spec.depth_scale,
                reason: "depth_scale (metres per unit) applies to depth, not to disparity: \
                         disparity is read in pixels as stored",
            });
        }
        (1.0, Some(fx as f64 * b as f64))
    } else {
        (spec.depth_scale.unwrap_or(DEFAULT_DEPTH_SCALE), None)
    };

    let (w, h, mut values) = if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        depth_png(bytes, scale, limits)?
    } else if bytes.starts_with(b"II*\0")
        || bytes.starts_with(b"MM\0*")
        || bytes.starts_with(b"II+\0")
        || bytes.starts_with(b"MM\0+")
    {
        depth_tiff(bytes, scale, limits)?
    } else if bytes.starts_with(b"\x93NUMPY") {
        depth_npy(bytes, scale, limits)?
    } else if is_pfm {
        depth_pfm(bytes, limits)?
    } else {
        return Err(DecodeError::UnsupportedFormat {
            field: FIELD,
            got: sniff_name(bytes),
            accepted: DEPTH_FORMATS,
        });
    };
    if let Some(fb) = fb {
        for v in &mut values {
            let d = *v as f64;
            *v = if d > 0.0 && d.is_finite() {
                (fb / d) as f32
            } else {
                0.0
            };
        }
    }
    Ok(Depth::from_metres(w, h, values))
}

type Raw = (usize, usize, Vec<f32>);

fn depth_png(bytes: &[u8], scale: f32, limits: &Limits) -> Result<Raw, DecodeError> {
    const FIELD: &str = "depth";
    let (decoder, _) = open_image(FIELD, bytes, limits, DEPTH_FORMATS)?;
    let ct = decoder.color_type();
    if ct != ColorType::L16 {
        return Err(DecodeError::BadDepthFormat {
            field: FIELD,
            message: format!(
                "depth PNG must be 16-bit single channel, got {} with {} bit(s) per channel",
                color_name(ct),
                ct.bits_per_pixel() / ct.channel_count() as u16
            ),
        });
    }
    let (w, h) = decoder.dimensions();
    let img =
        DynamicImage::from_decoder(decoder).map_err(|e| map_image_err(FIELD, "PNG", limits, e))?;
    let DynamicImage::ImageLuma16(buf) = img else {
        unreachable!("L16 decoder yields Luma16")
    };
    let values = buf.as_raw().iter().map(|&v| v as f32 * scale).collect();
    Ok((w as usize, h as usize, values))
}

fn color_name(ct: ColorType) -> &'static str {
    match ct {
        ColorType::L8 | ColorType::L16 => "grey",
        ColorType::La8 | ColorType::La16 => "grey+alpha",
        ColorType::Rgb8 | ColorType::Rgb16 | ColorType::Rgb32F => "RGB",
        ColorType::Rgba8 | ColorType::Rgba16 | ColorType::Rgba32F => "RGBA",
        _ => "unknown colour type",
    }
}

fn tiff_err(e: tiff::TiffError, limits: &Limits) -> DecodeError {
    use tiff::TiffError as T;
    const FIELD: &str = "depth";
    match e {
        T::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            DecodeError::Truncated {
                field: FIELD,
                format: "TIFF",
                detail: io.to_string(),
            }
        }
        T::LimitsExceeded => DecodeError::AllocationLimit {
            field: FIELD,
            max_alloc: alloc_budget(limits),
            detail: "TIFF decoding buffer".to_string(),
        },
        other => DecodeError::Corrupt {
            field: FIELD,
            format: "TIFF",
            detail: other.to_string(),
        },
    }
}

fn depth_tiff(bytes: &[u8], scale: f32, limits: &Limits) -> Result<Raw, DecodeError> {
    use tiff::decoder::{Decoder, DecodingResult};
    const FIELD: &str = "depth";
    let budget = usize::try_from(alloc_budget(limits)).unwrap_or(usize::MAX);
    let mut tl = tiff::decoder::Limits::default();
    tl.decoding_buffer_size = budget;
    tl.intermediate_buffer_size = budget;
    tiff_precheck(bytes)?;
    let mut dec = Decoder::new(Cursor::new(bytes))
        .map_err(|e| tiff_err(e, limits))?
        .with_limits(tl);
    let (w, h) = dec.dimensions().map_err(|e| tiff_err(e, limits))?;
    check_dims(FIELD, w as u64, h as u64, limits)?;
    let ct = dec.colortype().map_err(|e| tiff_err(e, limits))?;
    if !matches!(ct, tiff::ColorType::Gray(16 | 32 | 64)) {
        return Err(DecodeError::BadDepthFormat {
            field: FIELD,
            message: format!(
                "depth TIFF must be single-channel float32 (metres) or uint16, got {ct:?}"
            ),
        });
    }
    let values: Vec<f32> = match dec.read_image().map_err(|e| tiff_err(e, limits))? {
        DecodingResult::F32(v) => v,
        DecodingResult::F64(v) => v.into_iter().map(|z| z as f32).collect(),
        DecodingResult::U16(v) => v.into_iter().map(|z| z as f32 * scale).collect(),
        _ => {
            return Err(DecodeError::BadDepthFormat {
                field: FIELD,
                message: format!(
                    "depth TIFF must be float32 (metres) or uint16, got an integer {ct:?} sample format"
                ),
            })
        }
    };
    let n = w as usize * h as usize;
    if values.len() < n {
        return Err(DecodeError::Truncated {
            field: FIELD,
            format: "TIFF",
            detail: format!("{} of {n} samples", values.len()),
        });
    }
    Ok((w as usize, h as usize, values[..n].to_vec()))
}

/// Most entries accepted in a TIFF directory; a depth map needs about 12.
const TIFF_MAX_ENTRIES: u64 = 512;

/// Checks the `tiff` crate does not: it allocates a tag's or a strip's declared size before
/// reading it (found by fuzzing: a 2 KB file made it allocate 266 MB, not bounded by its
/// `Limits`). Every value and every strip / tile of the first directory must lie inside the
/// file, so no read can ask for more bytes than were uploaded.
fn tiff_precheck(bytes: &[u8]) -> Result<(), DecodeError> {
    let trunc = |detail: String| DecodeError::Truncated {
        field: "depth",
        format: "TIFF",
        detail,
    };
    let corrupt = |detail: String| DecodeError::Corrupt {
        field: "depth",
        format: "TIFF",
        detail,
    };
    let len = bytes.len() as u64;
    let le = bytes.starts_with(b"II");
    let uint = |at: u64, n: usize| -> Result<u64, DecodeError> {
        let start = usize::try_from(at).unwrap_or(usize::MAX);
        let b = start
            .checked_add(n)
            .and_then(|end| bytes.get(start..end))
            .ok_or_else(|| {
                trunc(format!(
                    "{n} bytes at offset {at} lie outside the {len}-byte file"
                ))
            })?;
        let mut v = 0u64;
        for i in 0..n {
            let byte = if le { b[n - 1 - i] } else { b[i] };
            v = (v << 8) | byte as u64;
        }
        Ok(v)
    };
    let big = uint(2, 2)? == 43;
    let (ifd, count_size, entry_size, inline) = if big {
        (uint(8, 8)?, 8usize, 20u64, 8u64)
    } else {
        (uint(4, 4)?, 2usize, 12u64, 4u64)
    };
    let n = uint(ifd, count_size)?;
    if n > TIFF_MAX_ENTRIES {
        return Err(corrupt(format!(
            "directory of {n} entries (at most {TIFF_MAX_ENTRIES})"
        )));
    }
    let first = ifd + count_size as u64;
    let mut offsets: Vec<Vec<u64>> = vec![Vec::new(); 2];
    let mut counts: Vec<Vec<u64>> = vec![Vec::new(); 2];
    for k in 0..n {
        let e = first + k * entry_size;
        let tag = uint(e, 2)?;
        let ty = uint(e + 2, 2)?;
        let count = if big {
            uint(e + 4, 8)?
        } else {
            uint(e + 4, 4)?
        };
        let value_at = e + if big { 12 } else { 8 };
        let size = match ty {
            1 | 2 | 6 | 7 => 1,
            3 | 8 => 2,
            4 | 9 | 11 | 13 => 4,
            5 | 10 | 12 | 16 | 17 | 18 => 8,
            _ => continue,
        };
        let total = count
            .checked_mul(size)
            .ok_or_else(|| corrupt(format!("tag {tag}: {count} values")))?;
        let data_at = if total <= inline {
            value_at
        } else {
            uint(value_at, inline as usize)?
        };
        if data_at.checked_add(total).is_none_or(|end| end > len) {
            return Err(trunc(format!(
                "tag {tag}: {total} bytes at offset {data_at} lie outside the {len}-byte file"
            )));
        }
        let slot = match tag {
            273 | 279 => 0, // StripOffsets, StripByteCounts
            324 | 325 => 1, // TileOffsets, TileByteCounts
            _ => continue,
        };
        if !matches!(size, 2 | 4 | 8) || ty == 11 || ty == 12 {
            return Err(corrupt(format!("tag {tag}: not an integer type ({ty})")));
        }
        let values = (0..count)
            .map(|i| uint(data_at + i * size, size as usize))
            .collect::<Result<Vec<u64>, _>>()?;
        if matches!(tag, 273 | 324) {
            offsets[slot] = values;
        } else {
            counts[slot] = values;
        }
    }
    for (offs, cnts) in offsets.iter().zip(&counts) {
        for (i, (o, c)) in offs.iter().zip(cnts).enumerate() {
            if o.checked_add(*c).is_none_or(|end| end > len) {
                return Err(trunc(format!(
                    "chunk {i}: {c} bytes at offset {o} lie outside the {len}-byte file"
                )));
            }
        }
    }
    Ok(())
}

fn depth_npy(bytes: &[u8], scale: f32, limits: &Limits) -> Result<Raw, DecodeError> {
    use npyz::{DType, TypeChar};
    const FIELD: &str = "depth";
    npy_precheck(bytes)?;
    let npy = npyz::NpyFile::new(bytes).map_err(|e| {
        if e.kind() == std::io::ErrorKind::UnexpectedEof {
            DecodeError::Truncated {
                field: FIELD,
                format: ".npy",
                detail: format!("header: {e}"),
            }
        } else {
            DecodeError::Corrupt {
                field: FIELD,
                format: ".npy",
                detail: e.to_string(),
            }
        }
    })?;
    let shape = npy.shape().to_vec();
    let &[h, w] = shape.as_slice() else {
        return Err(DecodeError::BadDepthFormat {
            field: FIELD,
            message: format!("depth .npy must be a 2-D array (rows, columns), got shape {shape:?}"),
        });
    };
    check_dims(FIELD, w, h, limits)?;
    let dtype = npy.dtype();
    let (kind, size) = match &dtype {
        DType::Plain(ts) => (ts.type_char(), ts.num_bytes().unwrap_or(0)),
        _ => (TypeChar::Object, 0),
    };
    let ok = matches!((kind, size), (TypeChar::Float, 4 | 8) | (TypeChar::Uint, 2));
    if !ok {
        return Err(DecodeError::BadDepthFormat {
            field: FIELD,
            message: format!(
                "depth .npy must be float32, float64 (metres) or uint16, got dtype {}",
                dtype.descr()
            ),
        });
    }
    let n = (w * h) as usize;
    let fortran = npy.order() == npyz::Order::Fortran;
    // Check the payload length before reading it (the reader now points at the data).
    let header = npy.header().clone();
    let data = npy.into_inner();
    if data.len() < n * size {
        return Err(DecodeError::Truncated {
            field: FIELD,
            format: ".npy",
            detail: format!("{} data bytes for {n} values of {size} bytes", data.len()),
        });
    }
    let npy = npyz::NpyFile::with_header(header, data);
    let read_err = |e: std::io::Error| DecodeError::Truncated {
        field: FIELD,
        format: ".npy",
        detail: e.to_string(),
    };
    let mut values: Vec<f32> = match (kind, size) {
        (TypeChar::Float, 4) => npy.into_vec::<f32>().map_err(read_err)?,
        (TypeChar::Float, _) => npy
            .into_vec::<f64>()
            .map_err(read_err)?
            .into_iter()
            .map(|z| z as f32)
            .collect(),
        _ => npy
            .into_vec::<u16>()
            .map_err(read_err)?
            .into_iter()
            .map(|z| z as f32 * scale)
            .collect(),
    };
    let (w, h) = (w as usize, h as usize);
    if fortran {
        // Column-major: element (r, c) is at c·h + r.
        let src = std::mem::take(&mut values);
        values = (0..n).map(|i| src[(i % w) * h + i / w]).collect();
    }
    Ok((w, h, values))
}

/// Largest accepted `.npy` header (dict text); real headers are about 100 bytes.
const NPY_MAX_HEADER: usize = 64 * 1024;
/// Deepest accepted bracket nesting in a `.npy` header dict; a 2-D header needs 2.
const NPY_MAX_NESTING: usize = 8;

/// Checks npyz does not: it allocates the declared header length before reading it (a v2 header
/// can claim 4 GiB), and parses the dict recursively (deep nesting could exhaust the stack).
fn npy_precheck(bytes: &[u8]) -> Result<(), DecodeError> {
    let trunc = |detail: String| DecodeError::Truncated {
        field: "depth",
        format: ".npy",
        detail,
    };
    let corrupt = |detail: String| DecodeError::Corrupt {
        field: "depth",
        format: ".npy",
        detail,
    };
    let major = *bytes.get(6).ok_or_else(|| trunc("no version".into()))?;
    let (start, len) = match major {
        1 => {
            let b = bytes
                .get(8..10)
                .ok_or_else(|| trunc("no header length".into()))?;
            (10, u16::from_le_bytes([b[0], b[1]]) as usize)
        }
        2 | 3 => {
            let b = bytes
                .get(8..12)
                .ok_or_else(|| trunc("no header length".into()))?;
            (12, u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
        }
        v => return Err(corrupt(format!("unsupported .npy version {v}"))),
    };
    if len > NPY_MAX_HEADER {
        return Err(corrupt(format!(
            "header of {len} bytes exceeds {NPY_MAX_HEADER}"
        )));
    }
    let Some(header) = bytes.get(start..start + len) else {
        return Err(trunc(format!(
            "header declares {len} bytes, {} present",
            bytes.len().saturating_sub(start)
        )));
    };
    let (mut depth, mut max_depth) = (0usize, 0usize);
    for &c in header {
        match c {
            b'(' | b'[' | b'{' => {
                depth += 1;
                max_depth = max_depth.max(depth);
            }
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    if max_depth > NPY_MAX_NESTING {
        return Err(corrupt(format!(
            "header nests {max_depth} levels deep (at most {NPY_MAX_NESTING})"
        )));
    }
    Ok(())
}

/// PFM (portable float map), grey: "Pf", "W H", scale (negative = little endian), then rows of
/// f32 from the bottom row up. Hand-written: three lines of header, no maintained crate needed.
fn depth_pfm(bytes: &[u8], limits: &Limits) -> Result<Raw, DecodeError> {
    const FIELD: &str = "depth";
    let trunc = |detail: String| DecodeError::Truncated {
        field: FIELD,
        format: "PFM",
        detail,
    };
    let corrupt = |detail: String| DecodeError::Corrupt {
        field: FIELD,
        format: "PFM",
        detail,
    };
    if bytes.starts_with(b"PF") {
        return Err(DecodeError::BadDepthFormat {
            field: FIELD,
            message: "depth PFM must be grey (Pf), got colour (PF)".to_string(),
        });
    }
    // Tokens separated by ASCII whitespace; exactly one whitespace byte ends the header.
    let mut pos = 0usize;
    let mut token = |what: &str| -> Result<String, DecodeError> {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() && pos - start < 64 {
            pos += 1;
        }
        if pos >= bytes.len() {
            return Err(trunc(format!("header ends before the {what}")));
        }
        Ok(String::from_utf8_lossy(&bytes[start..pos]).into_owned())
    };
    let magic = token("magic")?;
    if magic != "Pf" {
        return Err(corrupt(format!("bad magic {magic:?}")));
    }
    let w_s = token("width")?;
    let h_s = token("height")?;
    let s_s = token("scale")?;
    let w: u64 = w_s
        .parse()
        .map_err(|_| corrupt(format!("bad width {w_s:?}")))?;
    let h: u64 = h_s
        .parse()
        .map_err(|_| corrupt(format!("bad height {h_s:?}")))?;
    let s: f32 = s_s
        .parse()
        .map_err(|_| corrupt(format!("bad scale {s_s:?}")))?;
    if !(s.is_finite() && s != 0.0) {
        return Err(corrupt(format!(
            "scale must be finite and non-zero, got {s}"
        )));
    }
    check_dims(FIELD, w, h, limits)?;
    let data = &bytes[pos + 1..];
    let (w, h) = (w as usize, h as usize);
    let n = w * h;
    if data.len() < 4 * n {
        return Err(trunc(format!("{} data bytes for {n} floats", data.len())));
    }
    let little = s < 0.0;
    let mut values = vec![0f32; n];
    for (row_out, row_in) in values
        .chunks_exact_mut(w)
        .zip(data[..4 * n].chunks_exact(4 * w).rev())
    {
        for (v, b) in row_out.iter_mut().zip(row_in.chunks_exact(4)) {
            let b = [b[0], b[1], b[2], b[3]];
            *v = if little {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
        }
    }
    Ok((w, h, values))
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, Rgb};
    use proptest::prelude::*;

    fn encode(img: &DynamicImage, f: ImageFormat) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        img.write_to(&mut out, f).unwrap();
        out.into_inner()
    }

    fn rgb_pattern(w: u32, h: u32) -> image::RgbImage {
        ImageBuffer::from_fn(w, h, |x, y| {
            Rgb([(x * 17) as u8, (y * 29) as u8, ((x + y) * 7) as u8])
        })
    }

    fn depth16(w: u32, h: u32) -> ImageBuffer<Luma<u16>, Vec<u16>> {
        ImageBuffer::from_fn(w, h, |x, y| {
            Luma([if x == 0 {
                0
            } else {
                (500 + 37 * x + 101 * y) as u16
            }])
        })
    }

    fn npy(descr: &str, fortran: bool, shape: &[usize], data: &[u8]) -> Vec<u8> {
        let shape_s = match shape {
            [a] => format!("({a},)"),
            _ => format!(
                "({})",
                shape
                    .iter()
                    .map(|s| s.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        let mut dict = format!(
            "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape_s}, }}",
            if fortran { "True" } else { "False" }
        );
        while (10 + dict.len() + 1) % 64 != 0 {
            dict.push(' ');
        }
        dict.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
        out.extend_from_slice(dict.as_bytes());
        out.extend_from_slice(data);
        out
    }

    fn pfm(w: usize, h: usize, rows_top_down: &[f32], little: bool) -> Vec<u8> {
        let mut out =
            format!("Pf\n{w} {h}\n{}\n", if little { "-1.0" } else { "1.0" }).into_bytes();
        for row in rows_top_down.chunks(w).rev() {
            for v in row {
                out.extend_from_slice(&if little {
                    v.to_le_bytes()
                } else {
                    v.to_be_bytes()
                });
            }
        }
        out
    }

    fn tiff_f32(w: u32, h: u32, data: &[f32]) -> Vec<u8> {
        let mut out = Cursor::new(Vec::new());
        let mut enc = tiff::encoder::TiffEncoder::new(&mut out).unwrap();
        enc.write_image::<tiff::encoder::colortype::Gray32Float>(w, h, data)
            .unwrap();
        out.into_inner()
    }

    fn crc32(bytes: &[u8]) -> u32 {
        let mut c = !0u32;
        for &b in bytes {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }

    fn png_chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
        let mut out = (data.len() as u32).to_be_bytes().to_vec();
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        out.extend_from_slice(&body);
        out.extend_from_slice(&crc32(&body).to_be_bytes());
        out
    }

    /// A valid PNG signature + IHDR claiming `w × h`, then a tiny IDAT and IEND.
    fn png_bomb(w: u32, h: u32, bit_depth: u8, colour: u8) -> Vec<u8> {
        let mut ihdr = w.to_be_bytes().to_vec();
        ihdr.extend_from_slice(&h.to_be_bytes());
        ihdr.extend_from_slice(&[bit_depth, colour, 0, 0, 0]);
        let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
        out.extend(png_chunk(b"IHDR", &ihdr));
        out.extend(png_chunk(
            b"IDAT",
            &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
        ));
        out.extend(png_chunk(b"IEND", &[]));
        out
    }

    const L: Limits = Limits {
        max_pixels: 1 << 20,
        max_bytes: 1 << 22,
    };

    #[test]
    fn image_round_trips_lossless_formats() {
        let rgb = rgb_pattern(13, 7);
        for f in [ImageFormat::Png, ImageFormat::Pnm, ImageFormat::Tiff] {
            let bytes = encode(&DynamicImage::ImageRgb8(rgb.clone()), f);
            assert_eq!(decode_image(&bytes, &L).unwrap(), rgb, "{f:?}");
        }
        // Grey is replicated into R, G, B (PGM and PNG).
        let grey: image::GrayImage = ImageBuffer::from_fn(5, 4, |x, y| Luma([(x * 40 + y) as u8]));
        for f in [ImageFormat::Png, ImageFormat::Pnm] {
            let out =
                decode_image(&encode(&DynamicImage::ImageLuma8(grey.clone()), f), &L).unwrap();
            for (x, y, p) in out.enumerate_pixels() {
                let g = grey.get_pixel(x, y)[0];
                assert_eq!(p.0, [g, g, g], "{f:?}");
            }
        }
    }

    #[test]
    fn sixteen_bit_images_are_scaled_to_eight() {
        let img: ImageBuffer<Rgb<u16>, Vec<u16>> = ImageBuffer::from_fn(4, 3, |x, y| {
            Rgb([257 * (x as u16 * 60), 65535, 257 * y as u16])
        });
        let out = decode_image(
            &encode(&DynamicImage::ImageRgb16(img), ImageFormat::Png),
            &L,
        )
        .unwrap();
        for (x, y, p) in out.enumerate_pixels() {
            assert_eq!(p.0, [(x * 60) as u8, 255, y as u8]);
        }
    }

    #[test]
    fn jpeg_round_trips_approximately() {
        let img = image::RgbImage::from_pixel(16, 16, Rgb([200, 100, 50]));
        let out = decode_image(
            &encode(&DynamicImage::ImageRgb8(img), ImageFormat::Jpeg),
            &L,
        )
        .unwrap();
        assert_eq!(out.dimensions(), (16, 16));
        for p in out.pixels() {
            for (a, b) in p.0.iter().zip([200u8, 100, 50]) {
                assert!((*a as i32 - b as i32).abs() <= 4, "{p:?}");
            }
        }
    }

    #[test]
    fn depth_png_round_trip_and_scale() {
        let d = depth16(9, 5);
        let bytes = encode(&DynamicImage::ImageLuma16(d.clone()), ImageFormat::Png);
        let z = decode_depth(&bytes, &DepthSpec::default(), &L).unwrap();
        assert_eq!((z.width, z.height), (9, 5));
        for (x, y, p) in d.enumerate_pixels() {
            let want = p[0] as f32 * 0.001;
            assert!((z.at(x as usize, y as usize) - if x == 0 { 0.0 } else { want }).abs() < 1e-6);
        }
        let spec = DepthSpec {
            depth_scale: Some(0.0001),
            ..DepthSpec::default()
        };
        let z2 = decode_depth(&bytes, &spec, &L).unwrap();
        assert!((z2.at(8, 4) - (500 + 37 * 8 + 404) as f32 * 0.0001).abs() < 1e-6);
        assert!((z2.at(1, 0) - 0.0537).abs() < 1e-6);
        assert_eq!(z2.at(0, 0), 0.0, "raw 0 is missing");
    }

    #[test]
    fn eight_bit_or_rgb_png_is_not_depth() {
        let g8 = encode(
            &DynamicImage::ImageLuma8(ImageBuffer::new(3, 3)),
            ImageFormat::Png,
        );
        let rgb = encode(
            &DynamicImage::ImageRgb8(rgb_pattern(3, 3)),
            ImageFormat::Png,
        );
        let rgb16 = encode(
            &DynamicImage::ImageRgb16(ImageBuffer::new(3, 3)),
            ImageFormat::Png,
        );
        for (bytes, got) in [
            (g8, "grey with 8"),
            (rgb, "RGB with 8"),
            (rgb16, "RGB with 16"),
        ] {
            let e = decode_depth(&bytes, &DepthSpec::default(), &L).unwrap_err();
            assert_eq!(e.code(), "bad_depth_format");
            let msg = e.to_string();
            assert!(
                msg.contains("depth PNG must be 16-bit single channel, got") && msg.contains(got),
                "{msg}"
            );
            assert!(!e.is_limit());
        }
    }

    #[test]
    fn tiff_float_and_u16_depth() {
        let data = [1.5f32, 0.0, f32::NAN, f32::INFINITY, -2.0, 0.7];
        let z = decode_depth(&tiff_f32(3, 2, &data), &DepthSpec::default(), &L).unwrap();
        assert_eq!((z.width, z.height), (3, 2));
        assert_eq!(z.data, vec![1.5, 0.0, 0.0, 0.0, 0.0, 0.7]);
        let d = depth16(4, 3);
        let bytes = encode(&DynamicImage::ImageLuma16(d.clone()), ImageFormat::Tiff);
        let z = decode_depth(&bytes, &DepthSpec::default(), &L).unwrap();
        assert!((z.at(3, 2) - d.get_pixel(3, 2)[0] as f32 * 0.001).abs() < 1e-6);
        // An RGB TIFF is refused.
        let rgb = encode(
            &DynamicImage::ImageRgb8(rgb_pattern(3, 3)),
            ImageFormat::Tiff,
        );
        let e = decode_depth(&rgb, &DepthSpec::default(), &L).unwrap_err();
        assert_eq!(e.code(), "bad_depth_format", "{e}");
    }

    #[test]
    fn npy_float_u16_f64_and_fortran() {
        let vals = [1.0f32, 2.0, 3.0, 0.0, f32::NAN, 0.5];
        let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        let z = decode_depth(&npy("<f4", false, &[2, 3], &le), &DepthSpec::default(), &L).unwrap();
        assert_eq!((z.width, z.height), (3, 2));
        assert_eq!(z.data, vec![1.0, 2.0, 3.0, 0.0, 0.0, 0.5]);
        let be: Vec<u8> = vals
            .iter()
            .flat_map(|v| (*v as f64).to_be_bytes())
            .collect();
        let z = decode_depth(&npy(">f8", false, &[2, 3], &be), &DepthSpec::default(), &L).unwrap();
        assert_eq!(z.data, vec![1.0, 2.0, 3.0, 0.0, 0.0, 0.5]);
        let u: Vec<u8> = [1000u16, 0, 2500, 700]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let z = decode_depth(&npy("<u2", false, &[2, 2], &u), &DepthSpec::default(), &L).unwrap();
        for (a, b) in z.data.iter().zip([1.0, 0.0, 2.5, 0.7]) {
            assert!((a - b).abs() < 1e-6, "{:?}", z.data);
        }
        // Fortran order: memory holds columns; [[1, 2, 3], [4, 5, 6]] is stored 1 4 2 5 3 6.
        let f: Vec<u8> = [1f32, 4., 2., 5., 3., 6.]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let z = decode_depth(&npy("<f4", true, &[2, 3], &f), &DepthSpec::default(), &L).unwrap();
        assert_eq!(z.data, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn npy_rejects_wrong_shape_dtype_and_truncation() {
        let d = [0u8; 8 * 4];
        for shape in [&[8usize][..], &[2, 2, 2]] {
            let e =
                decode_depth(&npy("<f4", false, shape, &d), &DepthSpec::default(), &L).unwrap_err();
            assert_eq!(e.code(), "bad_depth_format", "{e}");
            assert!(e.to_string().contains("2-D"), "{e}");
        }
        let e =
            decode_depth(&npy("<i4", false, &[2, 2], &d), &DepthSpec::default(), &L).unwrap_err();
        assert_eq!(e.code(), "bad_depth_format", "{e}");
        let e = decode_depth(
            &npy("<f4", false, &[3, 3], &d[..20]),
            &DepthSpec::default(),
            &L,
        )
        .unwrap_err();
        assert_eq!(e.code(), "truncated", "{e}");
        assert!(e.to_string().contains("20 data bytes"), "{e}");
        let big = npy("<f4", false, &[100_000, 100_000], &d);
        let e = decode_depth(&big, &DepthSpec::default(), &Limits::default()).unwrap_err();
        assert!(e.is_limit() && e.code() == "too_many_pixels", "{e}");
    }

    #[test]
    fn npy_header_bombs_are_refused() {
        // v2 header claiming 4 GiB of dict text.
        let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
        v2.extend_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        v2.extend_from_slice(b"{'descr': '<f4'");
        let e = decode_depth(&v2, &DepthSpec::default(), &L).unwrap_err();
        assert_eq!(e.code(), "corrupt", "{e}");
        let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
        v2.extend_from_slice(&1000u32.to_le_bytes());
        v2.extend_from_slice(b"{'descr': '<f4'");
        let e = decode_depth(&v2, &DepthSpec::default(), &L).unwrap_err();
        assert_eq!(e.code(), "truncated", "{e}");
        // Deeply nested shape tuple: refused before the recursive parser sees it.
        let deep = format!("{}{}", "(".repeat(20_000), ")".repeat(20_000));
        let bytes = npy("<f4", false, &[1, 1], &[0; 4]);
        let text = String::from_utf8_lossy(&bytes[10..]).replace("(1, 1)", &deep);
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(text.len() as u16).to_le_bytes());
        b.extend_from_slice(text.as_bytes());
        let e = decode_depth(&b, &DepthSpec::default(), &L).unwrap_err();
        assert_eq!(e.code(), "corrupt", "{e}");
    }

    #[test]
    fn pfm_disparity_both_endians_bottom_up() {
        // Top row: 10, 20 px; bottom row: 0 (missing), 40 px. fx·b = 500 · 0.1 = 50.
        let rows = [10.0f32, 20.0, 0.0, 40.0];
        let spec = DepthSpec {
            baseline_m: Some(0.1),
            fx: Some(500.0),
            ..DepthSpec::default()
        };
        for little in [true, false] {
            let z = decode_depth(&pfm(2, 2, &rows, little), &spec, &L).unwrap();
            assert_eq!(z.data, vec![5.0, 2.5, 0.0, 1.25], "little={little}");
        }
        let e = decode_depth(&pfm(2, 2, &rows, true), &DepthSpec::default(), &L).unwrap_err();
        assert_eq!(e.code(), "bad_parameter");
        assert!(e.to_string().contains("baseline_m"), "{e}");
        let only_b = DepthSpec {
            baseline_m: Some(0.1),
            ..DepthSpec::default()
        };
        let e = decode_depth(&pfm(2, 2, &rows, true), &only_b, &L).unwrap_err();
        assert!(e.to_string().contains("fx"), "{e}");
        // Either one missing: the message names both.
        let only_fx = DepthSpec {
            fx: Some(500.0),
            ..DepthSpec::default()
        };
        for s in [only_b, only_fx, DepthSpec::default()] {
            let e = decode_depth(&pfm(2, 2, &rows, true), &s, &L).unwrap_err();
            let m = e.to_string();
            assert!(
                m.contains("fx (pixels)") && m.contains("baseline_m (metres)"),
                "{m}"
            );
            assert_eq!(e.code(), "bad_parameter");
        }
        let mut colour = pfm(2, 2, &rows, true);
        colour[1] = b'F';
        let e = decode_depth(&colour, &spec, &L).unwrap_err();
        assert_eq!(e.code(), "bad_depth_format", "{e}");
        let full = pfm(2, 2, &rows, true);
        let e = decode_depth(&full[..full.len() - 3], &spec, &L).unwrap_err();
        assert_eq!(e.code(), "truncated", "{e}");
        let e = decode_depth(b"Pf\n2 ", &spec, &L).unwrap_err();
        assert_eq!(e.code(), "truncated", "{e}");
    }

    #[test]
    fn sixteen_bit_disparity_is_pixels_not_scaled() {
        // A 16-bit PNG holding disparity 10 px and 40 px; fx · b = 500 · 0.1 = 50.
        let img = ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(2, 1, vec![10, 40]).unwrap();
        let bytes = encode(&DynamicImage::ImageLuma16(img), ImageFormat::Png);
        let spec = DepthSpec {
            baseline_m: Some(0.1),
            fx: Some(500.0),
            ..DepthSpec::default()
        };
        let z = decode_depth(&bytes, &spec, &L).unwrap();
        assert_eq!(z.data, vec![5.0, 1.25]);
        // Without fx: refused, not defaulted.
        let no_fx = DepthSpec {
            baseline_m: Some(0.1),
            ..DepthSpec::default()
        };
        let e = decode_depth(&bytes, &no_fx, &L).unwrap_err();
        assert!(
            matches!(e, DecodeError::BadParameter { name: "fx", .. }),
            "{e}"
        );
        // A depth_scale with disparity is refused, naming it.
        let scaled = DepthSpec {
            depth_scale: Some(0.001),
            ..spec
        };
        let e = decode_depth(&bytes, &scaled, &L).unwrap_err();
        assert!(
            matches!(
                e,
                DecodeError::BadParameter {
                    name: "depth_scale",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("not to disparity"), "{e}");
    }

    #[test]
    fn bad_parameters() {
        let bytes = encode(&DynamicImage::ImageLuma16(depth16(2, 2)), ImageFormat::Png);
        for (spec, name) in [
            (
                DepthSpec {
                    depth_scale: Some(0.0),
                    ..Default::default()
                },
                "depth_scale",
            ),
            (
                DepthSpec {
                    depth_scale: Some(-1.0),
                    ..Default::default()
                },
                "depth_scale",
            ),
            (
                DepthSpec {
                    depth_scale: Some(f32::NAN),
                    ..Default::default()
                },
                "depth_scale",
            ),
            (
                DepthSpec {
                    baseline_m: Some(-0.1),
                    fx: Some(500.0),
                    ..Default::default()
                },
                "baseline_m",
            ),
            (
                DepthSpec {
                    baseline_m: Some(0.1),
                    fx: Some(0.0),
                    ..Default::default()
                },
                "fx",
            ),
        ] {
            let e = decode_depth(&bytes, &spec, &L).unwrap_err();
            assert!(
                matches!(e, DecodeError::BadParameter { name: n, .. } if n == name),
                "{e}"
            );
            assert_eq!(e.code(), "bad_parameter");
            assert_eq!(e.field(), "depth");
        }
    }

    #[test]
    fn unknown_formats_name_the_accepted_ones() {
        let e = decode_image(b"hello world", &L).unwrap_err();
        assert_eq!(e.code(), "unsupported_format");
        assert!(e.to_string().contains(IMAGE_FORMATS), "{e}");
        let jpeg = encode(
            &DynamicImage::ImageRgb8(rgb_pattern(8, 8)),
            ImageFormat::Jpeg,
        );
        let e = decode_depth(&jpeg, &DepthSpec::default(), &L).unwrap_err();
        assert_eq!(e.code(), "unsupported_format");
        let msg = e.to_string();
        assert!(
            msg.contains("JPEG") && msg.contains(DEPTH_FORMATS) && msg.starts_with("depth:"),
            "{msg}"
        );
        assert_eq!(
            decode_image(b"", &L).unwrap_err().code(),
            "unsupported_format"
        );
    }

    #[test]
    fn byte_and_pixel_limits() {
        let tiny = Limits {
            max_pixels: 20,
            max_bytes: 1 << 20,
        };
        let rgb = DynamicImage::ImageRgb8(rgb_pattern(5, 5));
        for f in [
            ImageFormat::Png,
            ImageFormat::Jpeg,
            ImageFormat::Pnm,
            ImageFormat::Tiff,
        ] {
            let e = decode_image(&encode(&rgb, f), &tiny).unwrap_err();
            assert!(
                matches!(
                    e,
                    DecodeError::TooManyPixels {
                        width: 5,
                        height: 5,
                        pixels: 25,
                        max_pixels: 20,
                        ..
                    }
                ),
                "{f:?}: {e}"
            );
            assert!(e.is_limit());
        }
        let depths = [
            encode(&DynamicImage::ImageLuma16(depth16(5, 5)), ImageFormat::Png),
            tiff_f32(5, 5, &[1.0; 25]),
            npy("<f4", false, &[5, 5], &[0u8; 100]),
            pfm(5, 5, &[1.0; 25], true),
        ];
        let spec = DepthSpec {
            baseline_m: Some(0.1),
            fx: Some(500.0),
            ..Default::default()
        };
        for bytes in &depths {
            let e = decode_depth(bytes, &spec, &tiny).unwrap_err();
            assert_eq!(e.code(), "too_many_pixels", "{e}");
            let small = Limits {
                max_pixels: 1 << 20,
                max_bytes: bytes.len() - 1,
            };
            let e = decode_depth(bytes, &spec, &small).unwrap_err();
            assert!(
                matches!(e, DecodeError::BodyTooLarge { field: "depth", .. }) && e.is_limit(),
                "{e}"
            );
            assert!(decode_depth(bytes, &spec, &L).is_ok());
        }
        let e = decode_image(
            &[0u8; 100],
            &Limits {
                max_pixels: 10,
                max_bytes: 99,
            },
        )
        .unwrap_err();
        assert_eq!((e.code(), e.field()), ("body_too_large", "image"));
    }

    #[test]
    fn png_bomb_header_is_refused_before_allocation() {
        let l = Limits::default();
        let e = decode_image(&png_bomb(100_000, 100_000, 8, 2), &l).unwrap_err();
        assert!(
            matches!(
                e,
                DecodeError::TooManyPixels {
                    width: 100_000,
                    height: 100_000,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.is_limit());
        let e = decode_depth(
            &png_bomb(100_000, 100_000, 16, 0),
            &DepthSpec::default(),
            &l,
        )
        .unwrap_err();
        assert_eq!(e.code(), "too_many_pixels", "{e}");
        // Within limits the same crafted file is merely corrupt/truncated, never a panic.
        assert!(decode_image(&png_bomb(4, 4, 8, 2), &l).is_err());
    }

    #[test]
    fn truncated_inputs_are_errors() {
        let png = encode(
            &DynamicImage::ImageRgb8(rgb_pattern(40, 30)),
            ImageFormat::Png,
        );
        let e = decode_image(&png[..png.len() / 2], &L).unwrap_err();
        assert_eq!(e.code(), "truncated", "{e}");
        let d16 = encode(
            &DynamicImage::ImageLuma16(depth16(40, 30)),
            ImageFormat::Png,
        );
        let e = decode_depth(&d16[..d16.len() / 2], &DepthSpec::default(), &L).unwrap_err();
        assert_eq!(e.code(), "truncated", "{e}");
        let t = tiff_f32(40, 30, &[1.0; 1200]);
        for cut in [10, t.len() / 2, t.len() - 5] {
            let e = decode_depth(&t[..cut], &DepthSpec::default(), &L).unwrap_err();
            assert!(
                matches!(e.code(), "truncated" | "corrupt"),
                "cut {cut}: {e}"
            );
        }
        let ppm = encode(
            &DynamicImage::ImageRgb8(rgb_pattern(40, 30)),
            ImageFormat::Pnm,
        );
        assert!(decode_image(&ppm[..ppm.len() - 10], &L).is_err());
        let e = decode_depth(
            &npy("<f4", false, &[2, 2], &[])[..20],
            &DepthSpec::default(),
            &L,
        )
        .unwrap_err();
        assert_eq!(e.code(), "truncated", "{e}");
    }

    /// Every count of a real TIFF's directory, then every strip byte count, set huge: each is
    /// refused by the pre-check (the `tiff` crate would allocate the declared size first).
    #[test]
    fn tiff_values_beyond_the_file_are_refused() {
        let t = tiff_f32(6, 5, &[1.0; 30]);
        let ifd = u32::from_le_bytes(t[4..8].try_into().unwrap()) as usize;
        let n = u16::from_le_bytes(t[ifd..ifd + 2].try_into().unwrap()) as usize;
        assert!(n >= 8);
        for k in 0..n {
            let e = ifd + 2 + 12 * k;
            let tag = u16::from_le_bytes(t[e..e + 2].try_into().unwrap());
            let mut b = t.clone();
            b[e + 4..e + 8].copy_from_slice(&0x0fff_ffffu32.to_le_bytes());
            let r = decode_depth(&b, &DepthSpec::default(), &L);
            assert!(r.is_err(), "tag {tag} with a huge count accepted");
            if tag == 279 {
                // StripByteCounts (one LONG, inline): its value, not its count.
                let mut b = t.clone();
                b[e + 8..e + 12].copy_from_slice(&0x0fff_ffffu32.to_le_bytes());
                let e = decode_depth(&b, &DepthSpec::default(), &L).unwrap_err();
                assert_eq!(e.code(), "truncated", "{e}");
                assert!(e.to_string().contains("outside the"), "{e}");
            }
        }
        assert!(decode_depth(&t, &DepthSpec::default(), &L).is_ok());
    }

    #[test]
    fn error_codes_are_stable_snake_case() {
        let all = [
            "unsupported_format",
            "truncated",
            "corrupt",
            "too_many_pixels",
            "allocation_limit",
            "body_too_large",
            "bad_depth_format",
            "empty_image",
            "bad_parameter",
        ];
        for c in all {
            assert!(c.chars().all(|ch| ch.is_ascii_lowercase() || ch == '_'));
        }
        let e = DecodeError::Empty {
            field: "image",
            width: 0,
            height: 3,
        };
        assert_eq!(e.code(), "empty_image");
    }

    fn magic() -> impl Strategy<Value = Vec<u8>> {
        prop_oneof![
            Just(vec![]),
            Just(b"\x89PNG\r\n\x1a\n".to_vec()),
            Just(b"II*\0".to_vec()),
            Just(b"MM\0*".to_vec()),
            Just(b"\x93NUMPY\x01\x00".to_vec()),
            Just(b"Pf\n".to_vec()),
            Just(b"P5\n".to_vec()),
            Just(b"\xff\xd8\xff".to_vec()),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn arbitrary_bytes_never_panic(prefix in magic(), tail in proptest::collection::vec(any::<u8>(), 0..300)) {
            let mut bytes = prefix;
            bytes.extend(tail);
            let spec = DepthSpec { baseline_m: Some(0.1), fx: Some(500.0), ..Default::default() };
            let _ = decode_image(&bytes, &L);
            let _ = decode_depth(&bytes, &spec, &L);
            let _ = decode_depth(&bytes, &DepthSpec::default(), &L);
        }

        #[test]
        fn corrupted_valid_files_never_panic(which in 0usize..4, pos in any::<usize>(), val in any::<u8>(), cut in any::<usize>()) {
            let mut bytes = match which {
                0 => encode(&DynamicImage::ImageLuma16(depth16(6, 5)), ImageFormat::Png),
                1 => tiff_f32(6, 5, &[1.0; 30]),
                2 => npy("<f4", false, &[5, 6], &[0u8; 120]),
                _ => pfm(6, 5, &[1.0; 30], true),
            };
            let p = pos % bytes.len();
            bytes[p] = val;
            bytes.truncate(1 + cut % bytes.len());
            let spec = DepthSpec { baseline_m: Some(0.1), fx: Some(500.0), ..Default::default() };
            let _ = decode_image(&bytes, &L);
            let _ = decode_depth(&bytes, &spec, &L);
        }
    }
}
