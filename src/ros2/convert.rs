//! Messages in, messages out, without a network: `sensor_msgs/Image` + `CameraInfo` →
//! [`Frame`] (and the RGB image the overlay is drawn on), detections →
//! `vision_msgs/Detection2DArray` / `Detection3DArray`, the overlay → `Image`.
//!
//! Every problem with an input message is a [`ConvertError`] value (the node logs it and
//! skips the frame); nothing here panics on a message's content.

use image::RgbImage;

use super::msg::{
    BoundingBox2D, BoundingBox3D, CameraInfo, ColorRGBA, Detection2D, Detection2DArray,
    Detection3D, Detection3DArray, Header, Image, Marker, MarkerArray, ObjectHypothesis,
    ObjectHypothesisWithPose, Point, Point2D, Pose, Pose2D, PoseWithCovariance, Quaternion,
    Vector3,
};
use crate::detect::Detection;
use crate::geometry::Camera;
use crate::raster::{Depth, Frame, Gray};
use crate::scene::box3d::Box3d;

/// Colour encodings the node reads.
pub const COLOR_ENCODINGS: &[&str] = &["rgb8", "bgr8", "mono8", "rgba8", "bgra8"];
/// Depth encodings the node reads: `16UC1` in millimetres (or [`ReadOptions::depth_unit_m`]),
/// `32FC1` in metres.
pub const DEPTH_ENCODINGS: &[&str] = &["16UC1", "32FC1"];

/// The metres of one `16UC1` step that ROS's convention (REP 118) and every common driver
/// (RealSense, Azure Kinect, OAK, Orbbec) use: millimetres.
pub const MILLIMETRE: f32 = 1e-3;

/// How the node reads its input messages.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReadOptions {
    /// Largest accepted image, pixels (checked before anything is allocated).
    pub max_pixels: u64,
    /// Metres per step of a `16UC1` depth image: [`MILLIMETRE`] by default; 1e-4 for a
    /// sensor that streams tenths of a millimetre, say. `32FC1` is always metres.
    pub depth_unit_m: f32,
}

impl ReadOptions {
    /// `max_pixels`, with `16UC1` in millimetres.
    pub fn new(max_pixels: u64) -> ReadOptions {
        ReadOptions {
            max_pixels,
            depth_unit_m: MILLIMETRE,
        }
    }
}

/// Why a message could not become a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConvertError {
    /// An encoding this node does not read.
    #[error("{what} image: unsupported encoding {encoding:?} (supported: {supported})")]
    UnknownEncoding {
        /// `colour` or `depth`.
        what: &'static str,
        /// The encoding given.
        encoding: String,
        /// The encodings read, comma-separated.
        supported: String,
    },
    /// Zero rows or columns.
    #[error("{what} image is empty ({width}x{height})")]
    Empty {
        /// `colour` or `depth`.
        what: &'static str,
        /// Columns.
        width: u32,
        /// Rows.
        height: u32,
    },
    /// More pixels than the node accepts.
    #[error("{what} image has {pixels} pixels, more than the limit of {max}")]
    TooLarge {
        /// `colour` or `depth`.
        what: &'static str,
        /// Pixels.
        pixels: u64,
        /// Limit.
        max: u64,
    },
    /// A row length shorter than the pixels of a row.
    #[error("{what} image: step {step} is shorter than a row of {width} pixels ({row} bytes)")]
    StepTooSmall {
        /// `colour` or `depth`.
        what: &'static str,
        /// Step given.
        step: u32,
        /// Columns.
        width: u32,
        /// Bytes a row needs.
        row: u64,
    },
    /// Fewer data bytes than `step` and `height` need.
    #[error("{what} image: {len} data bytes, {need} needed for {height} rows of step {step}")]
    DataTooShort {
        /// `colour` or `depth`.
        what: &'static str,
        /// Bytes given.
        len: usize,
        /// Bytes needed.
        need: u64,
        /// Rows.
        height: u32,
        /// Step.
        step: u32,
    },
    /// Colour and depth sizes differ.
    #[error("depth is {depth_w}x{depth_h} but the colour image is {color_w}x{color_h}: depth must be aligned pixel for pixel with the colour image")]
    SizeMismatch {
        /// Colour columns.
        color_w: u32,
        /// Colour rows.
        color_h: u32,
        /// Depth columns.
        depth_w: u32,
        /// Depth rows.
        depth_h: u32,
    },
    /// No camera info for the frame.
    #[error("no camera info for this frame: the intrinsics come only from sensor_msgs/CameraInfo")]
    MissingCameraInfo,
    /// Camera info for another image size.
    #[error("camera info is for a {info_w}x{info_h} image (after binning and ROI) but the image is {image_w}x{image_h}")]
    CameraInfoSize {
        /// Columns the info describes.
        info_w: u32,
        /// Rows the info describes.
        info_h: u32,
        /// Image columns.
        image_w: u32,
        /// Image rows.
        image_h: u32,
    },
    /// Intrinsics that are not a camera (an uncalibrated all-zero `k`, NaN, …).
    #[error("camera info: {0}")]
    BadIntrinsics(String),
    /// A `16UC1` depth unit that is not a positive number of metres.
    #[error("depth unit must be a positive number of metres per 16UC1 step (got {0})")]
    BadDepthUnit(f32),
}

/// A converted frame: the detector's input and the RGB image the overlay is drawn on.
#[derive(Debug, Clone)]
pub struct Converted {
    /// Grey image, depth in metres, intrinsics.
    pub frame: Frame,
    /// The colour image as RGB (grey replicated for `mono8`).
    pub rgb: RgbImage,
}

/// Bytes per pixel and channel order of a colour encoding.
fn color_layout(encoding: &str) -> Option<(usize, [usize; 3])> {
    match encoding {
        "rgb8" => Some((3, [0, 1, 2])),
        "bgr8" => Some((3, [2, 1, 0])),
        "rgba8" => Some((4, [0, 1, 2])),
        "bgra8" => Some((4, [2, 1, 0])),
        "mono8" => Some((1, [0, 0, 0])),
        _ => None,
    }
}

/// Check size, step and data length; the bytes of each row's pixels (padding skipped).
fn rows<'a>(
    img: &'a Image,
    what: &'static str,
    bpp: usize,
    max_pixels: u64,
) -> Result<impl Iterator<Item = &'a [u8]> + 'a, ConvertError> {
    let (w, h) = (img.width, img.height);
    if w == 0 || h == 0 {
        return Err(ConvertError::Empty {
            what,
            width: w,
            height: h,
        });
    }
    let pixels = w as u64 * h as u64;
    if pixels > max_pixels {
        return Err(ConvertError::TooLarge {
            what,
            pixels,
            max: max_pixels,
        });
    }
    let row = w as u64 * bpp as u64;
    if (img.step as u64) < row {
        return Err(ConvertError::StepTooSmall {
            what,
            step: img.step,
            width: w,
            row,
        });
    }
    // The last row needs no padding after its pixels.
    let need = img.step as u64 * (h as u64 - 1) + row;
    if (img.data.len() as u64) < need {
        return Err(ConvertError::DataTooShort {
            what,
            len: img.data.len(),
            need: img.step as u64 * h as u64,
            height: h,
            step: img.step,
        });
    }
    let (step, row) = (img.step as usize, row as usize);
    Ok((0..h as usize).map(move |y| &img.data[y * step..y * step + row]))
}

/// A colour `Image` (`rgb8`, `bgr8`, `mono8`, and `rgba8` / `bgra8` with alpha ignored) as RGB.
pub fn color_image(img: &Image, max_pixels: u64) -> Result<RgbImage, ConvertError> {
    let Some((bpp, [r, g, b])) = color_layout(&img.encoding) else {
        return Err(ConvertError::UnknownEncoding {
            what: "colour",
            encoding: img.encoding.clone(),
            supported: COLOR_ENCODINGS.join(", "),
        });
    };
    // Checked before anything is allocated: a header may lie about the size.
    let rows = rows(img, "colour", bpp, max_pixels)?;
    let mut out = Vec::with_capacity(img.width as usize * img.height as usize * 3);
    for row in rows {
        for px in row.chunks_exact(bpp) {
            out.extend_from_slice(&[px[r], px[g], px[b]]);
        }
    }
    Ok(RgbImage::from_raw(img.width, img.height, out).expect("buffer sized to width × height × 3"))
}

/// A depth `Image` in metres: `16UC1` is millimetres (0 = missing), `32FC1` metres (NaN, 0
/// and out-of-range values = missing), either byte order per `is_bigendian`.
pub fn depth_image(img: &Image, max_pixels: u64) -> Result<Depth, ConvertError> {
    depth_image_in(img, &ReadOptions::new(max_pixels))
}

/// [`depth_image`] with `16UC1` steps of `opts.depth_unit_m` metres.
pub fn depth_image_in(img: &Image, opts: &ReadOptions) -> Result<Depth, ConvertError> {
    let (max_pixels, unit) = (opts.max_pixels, opts.depth_unit_m);
    if !(unit.is_finite() && unit > 0.0) {
        return Err(ConvertError::BadDepthUnit(unit));
    }
    let be = img.is_bigendian != 0;
    let bpp = match img.encoding.as_str() {
        "16UC1" => 2,
        "32FC1" => 4,
        other => {
            return Err(ConvertError::UnknownEncoding {
                what: "depth",
                encoding: other.to_string(),
                supported: DEPTH_ENCODINGS.join(", "),
            })
        }
    };
    // Checked before anything is allocated: a header may lie about the size.
    let rows = rows(img, "depth", bpp, max_pixels)?;
    let mut out = Vec::with_capacity(img.width as usize * img.height as usize);
    match bpp {
        2 => {
            for row in rows {
                out.extend(row.chunks_exact(2).map(|b| {
                    let v = if be {
                        u16::from_be_bytes([b[0], b[1]])
                    } else {
                        u16::from_le_bytes([b[0], b[1]])
                    };
                    v as f32 * unit
                }));
            }
        }
        _ => {
            for row in rows {
                out.extend(row.chunks_exact(4).map(|b| {
                    let a = [b[0], b[1], b[2], b[3]];
                    if be {
                        f32::from_be_bytes(a)
                    } else {
                        f32::from_le_bytes(a)
                    }
                }));
            }
        }
    }
    Ok(Depth::from_metres(
        img.width as usize,
        img.height as usize,
        out,
    ))
}

/// The pinhole intrinsics of a `width × height` image from its `CameraInfo`, as
/// image_geometry's `PinholeCameraModel` reads them: from the projection matrix `p` =
/// `[fx' 0 cx' Tx; 0 fy' cy' Ty; 0 0 1 0]` when it is set (`p[0]` and `p[5]` non-zero: the
/// intrinsics of the *rectified* image, which is what `image_rect*` topics and aligned depth
/// carry), else from `k` = `[fx 0 cx; 0 fy cy; 0 0 1]` (a driver that fills only `k`). The
/// translation `Tx` of a stereo pair's second camera is not used. A region of interest shifts
/// the principal point by its offset, binning divides focal lengths and principal point. The
/// info's size (its ROI's when set, divided by the binning) must be the image's, unless the
/// info leaves its size at 0. Distortion is not applied: the detector expects rectified (or
/// lightly distorted) images, as its HTTP door does.
pub fn camera(info: &CameraInfo, width: u32, height: u32) -> Result<Camera, ConvertError> {
    let bx = info.binning_x.max(1) as f64;
    let by = info.binning_y.max(1) as f64;
    let roi = &info.roi;
    let roi_set = roi.width > 0 && roi.height > 0;
    let (full_w, full_h, ox, oy) = if roi_set {
        (
            roi.width,
            roi.height,
            roi.x_offset as f64,
            roi.y_offset as f64,
        )
    } else {
        (info.width, info.height, 0.0, 0.0)
    };
    if full_w != 0 || full_h != 0 {
        let (iw, ih) = ((full_w as f64 / bx) as u32, (full_h as f64 / by) as u32);
        if (iw, ih) != (width, height) {
            return Err(ConvertError::CameraInfoSize {
                info_w: iw,
                info_h: ih,
                image_w: width,
                image_h: height,
            });
        }
    }
    let (p, k) = (&info.p, &info.k);
    let (fx, fy, cx, cy) = if p[0] != 0.0 && p[5] != 0.0 {
        (p[0], p[5], p[2], p[6])
    } else {
        (k[0], k[4], k[2], k[5])
    };
    let fx = fx / bx;
    let fy = fy / by;
    let cx = (cx - ox) / bx;
    let cy = (cy - oy) / by;
    Camera::new(fx as f32, fy as f32, cx as f32, cy as f32)
        .map_err(|e| ConvertError::BadIntrinsics(e.to_string()))
}

/// A colour image, its aligned depth (if any) and its camera info into a frame. Depth must
/// have the colour image's size; the camera info is required (an error value without it).
pub fn frame(
    color: &Image,
    depth: Option<&Image>,
    info: Option<&CameraInfo>,
    max_pixels: u64,
) -> Result<Converted, ConvertError> {
    frame_in(color, depth, info, &ReadOptions::new(max_pixels))
}

/// [`frame`] with the node's [`ReadOptions`] (its `16UC1` depth unit).
pub fn frame_in(
    color: &Image,
    depth: Option<&Image>,
    info: Option<&CameraInfo>,
    opts: &ReadOptions,
) -> Result<Converted, ConvertError> {
    let max_pixels = opts.max_pixels;
    let info = info.ok_or(ConvertError::MissingCameraInfo)?;
    if let Some(d) = depth {
        if (d.width, d.height) != (color.width, color.height) {
            return Err(ConvertError::SizeMismatch {
                color_w: color.width,
                color_h: color.height,
                depth_w: d.width,
                depth_h: d.height,
            });
        }
    }
    let cam = camera(info, color.width, color.height)?;
    let rgb = color_image(color, max_pixels)?;
    let metres = depth.map(|d| depth_image_in(d, opts)).transpose()?;
    let gray = Gray::from_rgb(&rgb);
    // Sizes were checked above, so this cannot fail; mapped all the same, never unwrapped.
    let frame = Frame::new(gray, metres, cam)
        .map_err(|_| ConvertError::SizeMismatch {
            color_w: color.width,
            color_h: color.height,
            depth_w: depth.map_or(0, |d| d.width),
            depth_h: depth.map_or(0, |d| d.height),
        })?
        .with_color(rgb.clone());
    Ok(Converted { frame, rgb })
}

/// The hypothesis of one detection: class and score, and its 3D position (camera optical
/// frame: x right, y down, z forward) as the pose when depth gave one (identity orientation,
/// zero covariance = unknown).
fn hypothesis(d: &Detection) -> ObjectHypothesisWithPose {
    let mut pose = PoseWithCovariance::default();
    if let Some([x, y, z]) = d.position_m {
        pose.pose.position = Point {
            x: x as f64,
            y: y as f64,
            z: z as f64,
        };
    }
    ObjectHypothesisWithPose {
        hypothesis: ObjectHypothesis {
            class_id: d.class.clone(),
            score: d.score as f64,
        },
        pose,
    }
}

/// Detections as a `Detection2DArray` stamped with the colour image's header: one
/// `Detection2D` per detection, score descending, `id` its index (the same `id` as its
/// `Detection3D`), one hypothesis (class, score, 3D position as the pose when known), the
/// box centre and size in pixels.
pub fn detection_2d_array(header: &Header, dets: &[Detection]) -> Detection2DArray {
    detection_2d_array_with_ids(header, dets, &index_ids(dets.len()))
}

/// `"0"`, `"1"`, …: the ids of detections that are not tracked.
pub fn index_ids(n: usize) -> Vec<String> {
    (0..n).map(|i| i.to_string()).collect()
}

/// [`detection_2d_array`] with the detections' ids given (the node's track ids,
/// [`crate::detect::track`]); `ids[i]` is detection `i`'s.
///
/// # Panics
/// If `ids` is shorter than `dets` (a programmer's error).
pub fn detection_2d_array_with_ids(
    header: &Header,
    dets: &[Detection],
    ids: &[String],
) -> Detection2DArray {
    assert!(ids.len() >= dets.len(), "one id per detection");
    Detection2DArray {
        header: header.clone(),
        detections: dets
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let (cx, cy) = d.bbox.center();
                Detection2D {
                    header: header.clone(),
                    results: vec![hypothesis(d)],
                    bbox: BoundingBox2D {
                        center: Pose2D {
                            position: Point2D {
                                x: cx as f64,
                                y: cy as f64,
                            },
                            theta: 0.0,
                        },
                        size_x: d.bbox.width() as f64,
                        size_y: d.bbox.height() as f64,
                    },
                    id: ids[i].clone(),
                }
            })
            .collect(),
    }
}

/// The detections that have a 3D position, as a `Detection3DArray` in the camera optical
/// frame of the colour image's header. A detection with a 3D box (`box3d`, from its segment)
/// publishes it: the box's centre and orientation as the pose, its `size_m` (length along
/// the box's x, the footprint's major axis; width; height along its z, the support's normal,
/// up) as the size. One without (a window search, or a segment whose box could not be
/// fitted) keeps the older approximation: the centre at `position_m` with the identity
/// orientation, its size `extent_m` (width, height, length) along the camera's (x, y, z), or
/// without `extent_m` the 2D box's size back-projected at its depth and 0 along z.
/// `id` is the index of the detection in the `Detection2DArray`.
pub fn detection_3d_array(header: &Header, dets: &[Detection], cam: &Camera) -> Detection3DArray {
    detection_3d_array_with_ids(header, dets, cam, &index_ids(dets.len()))
}

/// [`detection_3d_array`] with the detections' ids given (as
/// [`detection_2d_array_with_ids`]).
///
/// # Panics
/// If `ids` is shorter than `dets` (a programmer's error).
pub fn detection_3d_array_with_ids(
    header: &Header,
    dets: &[Detection],
    cam: &Camera,
    ids: &[String],
) -> Detection3DArray {
    assert!(ids.len() >= dets.len(), "one id per detection");
    let point = |[x, y, z]: [f32; 3]| Point {
        x: x as f64,
        y: y as f64,
        z: z as f64,
    };
    let vector = |[x, y, z]: [f32; 3]| Vector3 {
        x: x as f64,
        y: y as f64,
        z: z as f64,
    };
    Detection3DArray {
        header: header.clone(),
        detections: dets
            .iter()
            .enumerate()
            .filter_map(|(i, d)| {
                let finite = d.box3d.filter(|b| {
                    b.center_m
                        .iter()
                        .chain(&b.size_m)
                        .chain(&b.orientation_xyzw)
                        .all(|v| v.is_finite())
                });
                let (center, size) = match finite {
                    Some(b) => {
                        let [qx, qy, qz, qw] = b.orientation_xyzw.map(|v| v as f64);
                        let pose = Pose {
                            position: point(b.center_m),
                            orientation: Quaternion {
                                x: qx,
                                y: qy,
                                z: qz,
                                w: qw,
                            },
                        };
                        (pose, vector(b.size_m))
                    }
                    None => {
                        let [x, y, z] = d.position_m?;
                        let size = match d.extent_m {
                            Some([w, l, h]) => vector([w, h, l]),
                            None => vector([
                                d.bbox.width() * z / cam.fx,
                                d.bbox.height() * z / cam.fy,
                                0.0,
                            ]),
                        };
                        let pose = Pose {
                            position: point([x, y, z]),
                            orientation: Quaternion::default(),
                        };
                        (pose, size)
                    }
                };
                Some(Detection3D {
                    header: header.clone(),
                    results: vec![hypothesis(d)],
                    bbox: BoundingBox3D { center, size },
                    id: ids[i].clone(),
                })
            })
            .collect(),
    }
}

/// A class's marker colour: a hue from the class name's FNV-1a hash, so that a class keeps
/// its colour across frames and runs; light grey for the unknown objects (`object`).
fn class_color(class: &str, a: f32) -> ColorRGBA {
    if class == crate::detect::unknown::UNKNOWN_CLASS {
        return ColorRGBA {
            r: 0.75,
            g: 0.75,
            b: 0.75,
            a,
        };
    }
    let mut h: u32 = 0x811c_9dc5;
    for b in class.bytes() {
        h = (h ^ b as u32).wrapping_mul(0x0100_0193);
    }
    let hue = (h % 360) as f32 / 60.0;
    let x = 1.0 - (hue % 2.0 - 1.0).abs();
    let (r, g, b) = match hue as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    ColorRGBA { r, g, b, a }
}

/// The detections' 3D boxes as RViz markers, in the camera optical frame of `header`: first
/// a `DELETEALL` (so the last frame's boxes go), then for each detection with a finite
/// `box3d` a `LINE_LIST` wireframe of its 12 edges (namespace `boxes`) and a
/// `TEXT_VIEW_FACING` label `class score #id` just above its top (namespace `labels`), both
/// with marker id `i` (the detection's index) and its class's colour.
pub fn marker_array(header: &Header, dets: &[Detection], ids: &[String]) -> MarkerArray {
    let point = |[x, y, z]: [f32; 3]| Point {
        x: x as f64,
        y: y as f64,
        z: z as f64,
    };
    let identity = Pose {
        position: Point::default(),
        orientation: Quaternion::default(),
    };
    let mut markers = vec![Marker {
        header: header.clone(),
        action: Marker::DELETEALL,
        pose: identity,
        ..Marker::default()
    }];
    for (i, d) in dets.iter().enumerate() {
        let Some(b) = d.box3d.filter(|b| {
            b.center_m
                .iter()
                .chain(&b.size_m)
                .chain(&b.orientation_xyzw)
                .all(|v| v.is_finite())
        }) else {
            continue;
        };
        let c = b.corners();
        let id = i32::try_from(i).unwrap_or(i32::MAX);
        markers.push(Marker {
            header: header.clone(),
            ns: "boxes".into(),
            id,
            kind: Marker::LINE_LIST,
            action: Marker::ADD,
            pose: identity,
            scale: Vector3 {
                x: 0.004,
                ..Vector3::default()
            },
            color: class_color(&d.class, 1.0),
            points: Box3d::EDGES
                .iter()
                .flat_map(|&(a, e)| [point(c[a]), point(c[e])])
                .collect(),
            ..Marker::default()
        });
        // Above the top face: the camera's "up" is −y; the box's top is the highest corner.
        let top = c.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
        markers.push(Marker {
            header: header.clone(),
            ns: "labels".into(),
            id,
            kind: Marker::TEXT_VIEW_FACING,
            action: Marker::ADD,
            pose: Pose {
                position: point([b.center_m[0], top - 0.03, b.center_m[2]]),
                orientation: Quaternion::default(),
            },
            scale: Vector3 {
                z: 0.03,
                ..Vector3::default()
            },
            color: class_color(&d.class, 1.0),
            text: format!("{} {:.2} #{}", d.class, d.score, ids[i]),
            ..Marker::default()
        });
    }
    MarkerArray { markers }
}

/// An RGB image as an `rgb8` `Image` with the given header (no row padding).
pub fn rgb_message(header: &Header, img: &RgbImage) -> Image {
    Image {
        header: header.clone(),
        height: img.height(),
        width: img.width(),
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: img.width() * 3,
        data: img.as_raw().clone(),
    }
}

/// The overlay of the server's `annotate=true` (object segments, then boxes and labels:
/// [`crate::draw::overlay_scene`]) as an `rgb8` `Image`.
pub fn overlay_message(
    header: &Header,
    rgb: &RgbImage,
    segments: &[crate::scene::Segment],
    dets: &[Detection],
    camera: &Camera,
) -> Image {
    rgb_message(
        header,
        &crate::draw::overlay_scene(rgb, segments, dets, camera),
    )
}

/// A depth map as a `16UC1` `Image` in millimetres (little-endian, no padding; missing and
/// beyond-65.535 m depths become 0): what RGB-D drivers publish, for publishers and tests.
pub fn depth_16uc1_message(header: &Header, depth: &Depth) -> Image {
    let data = depth
        .data
        .iter()
        .flat_map(|&z| {
            let mm = (z * 1000.0).round();
            let v = if mm > 0.0 && mm <= u16::MAX as f32 {
                mm as u16
            } else {
                0
            };
            v.to_le_bytes()
        })
        .collect();
    Image {
        header: header.clone(),
        height: depth.height as u32,
        width: depth.width as u32,
        encoding: "16UC1".into(),
        is_bigendian: 0,
        step: depth.width as u32 * 2,
        data,
    }
}

/// The `CameraInfo` of an undistorted pinhole camera for a `width × height` image (`k` and
/// `p` from the intrinsics, `r` the identity, `plumb_bob` with zero distortion).
pub fn camera_info_message(header: &Header, cam: &Camera, width: u32, height: u32) -> CameraInfo {
    let (fx, fy, cx, cy) = (cam.fx as f64, cam.fy as f64, cam.cx as f64, cam.cy as f64);
    CameraInfo {
        header: header.clone(),
        height,
        width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: Default::default(),
    }
}
