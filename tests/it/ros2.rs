//! The ROS 2 node (feature `ros2`): the CDR encoding against bytes written by hand from the
//! CDR rules, Image / CameraInfo → Frame, the stamp matcher and the latest-frame slot, a
//! synthetic frame through the whole network-free step, and an in-process DDS loopback
//! (a publisher node sends the frame, a subscriber receives the Detection2DArray).

use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use depthprior::detect::{detect, DetectParams, SearchMode};
use depthprior::engine::Engine;
use depthprior::geometry::{BBox, Camera};
use depthprior::model::Registry;
use depthprior::raster::{Depth, Frame, Gray};
use depthprior::ros2::convert::{self, ConvertError, ReadOptions};
use depthprior::ros2::matcher::{FrameMatcher, LatestSlot, MatchedFrame};
use depthprior::ros2::msg::*;
use depthprior::ros2::node::{process_frame, NodeConfig, Qos, Topics};
use depthprior::synth::{generate, SynthConfig, SynthFrame};

// ---------------------------------------------------------------------------------------
// CDR: expected bytes written by hand from the rules (encapsulation header 00 01 00 00 =
// CDR little-endian; primitives aligned to their size counted from the end of that header,
// float64 to 8; strings: u32 length including the NUL, bytes, NUL; sequences: u32 count;
// fixed arrays: no count). Little-endian float64 values used below:
//   0.5 = 3FE0.. , 0.75 = 3FE8.. , 1 = 3FF0.. , 2 = 4000.. , 3 = 4008.. , 4 = 4010.. ,
//   6 = 4018.. , 10 = 4024.. , 20 = 4034.. (high bytes; the six low bytes are 0)
// ---------------------------------------------------------------------------------------

/// A float64 whose six low bytes are 0, little-endian: `[0, 0, 0, 0, 0, 0, b6, b7]`.
fn f64le(b6: u8, b7: u8) -> [u8; 8] {
    [0, 0, 0, 0, 0, 0, b6, b7]
}

#[test]
fn cdr_header_is_the_known_bytes() {
    let h = Header {
        stamp: Time { sec: 1, nanosec: 2 },
        frame_id: "cam".into(),
    };
    let want: Vec<u8> = vec![
        0x00, 0x01, 0x00, 0x00, // encapsulation: CDR_LE, options 0
        0x01, 0x00, 0x00, 0x00, // stamp.sec = 1
        0x02, 0x00, 0x00, 0x00, // stamp.nanosec = 2
        0x04, 0x00, 0x00, 0x00, // frame_id length 4 ("cam" + NUL)
        b'c', b'a', b'm', 0x00,
    ];
    assert_eq!(to_cdr(&h).unwrap(), want);
    assert_eq!(from_cdr::<Header>(&want).unwrap(), h);
}

#[test]
fn cdr_float64_is_aligned_to_8_after_the_encapsulation_header() {
    // "ab" + NUL ends at body offset 7: one pad byte, then the float64 at offset 8. (Counted
    // from the start of the buffer, the header included, it would need 5 pad bytes.)
    let o = ObjectHypothesis {
        class_id: "ab".into(),
        score: 0.5,
    };
    let mut want: Vec<u8> = vec![
        0x00, 0x01, 0x00, 0x00, // encapsulation
        0x03, 0x00, 0x00, 0x00, // class_id length 3
        b'a', b'b', 0x00, // "ab\0"
        0x00, // padding to 8
    ];
    want.extend(f64le(0xE0, 0x3F)); // score 0.5
    assert_eq!(to_cdr(&o).unwrap(), want);
    assert_eq!(from_cdr::<ObjectHypothesis>(&want).unwrap(), o);
}

#[test]
fn cdr_image_octets_and_padding_are_the_known_bytes() {
    let img = Image {
        header: Header::default(),
        height: 1,
        width: 2,
        encoding: "mono8".into(),
        is_bigendian: 0,
        step: 2,
        data: vec![0x0A, 0x0B],
    };
    let want: Vec<u8> = vec![
        0x00, 0x01, 0x00, 0x00, // encapsulation
        0, 0, 0, 0, // stamp.sec
        0, 0, 0, 0, // stamp.nanosec
        0x01, 0x00, 0x00, 0x00, // frame_id length 1 (empty + NUL)
        0x00, // NUL, body offset 13
        0, 0, 0, // pad to 16
        0x01, 0x00, 0x00, 0x00, // height 1
        0x02, 0x00, 0x00, 0x00, // width 2
        0x06, 0x00, 0x00, 0x00, // encoding length 6
        b'm', b'o', b'n', b'o', b'8', 0x00, // body offset 34
        0x00, // is_bigendian (uint8), offset 35
        0x00, // pad to 36
        0x02, 0x00, 0x00, 0x00, // step 2
        0x02, 0x00, 0x00, 0x00, // data: 2 octets
        0x0A, 0x0B,
    ];
    assert_eq!(to_cdr(&img).unwrap(), want);
    assert_eq!(from_cdr::<Image>(&want).unwrap(), img);
}

fn tiny_detection_array() -> Detection2DArray {
    let header = Header {
        stamp: Time { sec: 7, nanosec: 8 },
        frame_id: "c".into(),
    };
    Detection2DArray {
        header: header.clone(),
        detections: vec![Detection2D {
            header,
            results: vec![ObjectHypothesisWithPose {
                hypothesis: ObjectHypothesis {
                    class_id: "box".into(),
                    score: 0.75,
                },
                pose: PoseWithCovariance {
                    pose: Pose {
                        position: Point {
                            x: 1.0,
                            y: 2.0,
                            z: 3.0,
                        },
                        orientation: Quaternion::default(),
                    },
                    covariance: [0.0; 36],
                },
            }],
            bbox: BoundingBox2D {
                center: Pose2D {
                    position: Point2D { x: 10.0, y: 20.0 },
                    theta: 0.0,
                },
                size_x: 4.0,
                size_y: 6.0,
            },
            id: "0".into(),
        }],
    }
}

#[test]
fn cdr_detection2d_array_is_the_known_bytes() {
    let mut want: Vec<u8> = vec![
        0x00, 0x01, 0x00, 0x00, // encapsulation
        // Detection2DArray.header (body offset 0)
        0x07, 0x00, 0x00, 0x00, // stamp.sec 7
        0x08, 0x00, 0x00, 0x00, // stamp.nanosec 8
        0x02, 0x00, 0x00, 0x00, // frame_id length 2
        b'c', 0x00, // offset 14
        0x00, 0x00, // pad to 16
        0x01, 0x00, 0x00, 0x00, // detections: 1 element
        // Detection2D.header (offset 20)
        0x07, 0x00, 0x00, 0x00, //
        0x08, 0x00, 0x00, 0x00, //
        0x02, 0x00, 0x00, 0x00, //
        b'c', 0x00, // offset 34
        0x00, 0x00, // pad to 36
        0x01, 0x00, 0x00, 0x00, // results: 1 element
        // ObjectHypothesisWithPose.hypothesis (offset 40)
        0x04, 0x00, 0x00, 0x00, // class_id length 4
        b'b', b'o', b'x', 0x00, // offset 48: aligned for the float64
    ];
    want.extend(f64le(0xE8, 0x3F)); // score 0.75
    want.extend(f64le(0xF0, 0x3F)); // pose.position.x 1
    want.extend(f64le(0x00, 0x40)); // y 2
    want.extend(f64le(0x08, 0x40)); // z 3
    want.extend([0u8; 24]); // orientation x, y, z = 0
    want.extend(f64le(0xF0, 0x3F)); // orientation w 1
    want.extend([0u8; 36 * 8]); // covariance: float64[36], no count
    want.extend(f64le(0x24, 0x40)); // bbox.center.position.x 10 (offset 400)
    want.extend(f64le(0x34, 0x40)); // bbox.center.position.y 20
    want.extend([0u8; 8]); // bbox.center.theta 0
    want.extend(f64le(0x10, 0x40)); // size_x 4
    want.extend(f64le(0x18, 0x40)); // size_y 6
    want.extend([0x02, 0x00, 0x00, 0x00, b'0', 0x00]); // id "0" (offset 440)
    assert_eq!(want.len(), 4 + 446);
    let msg = tiny_detection_array();
    assert_eq!(to_cdr(&msg).unwrap(), want);
    assert_eq!(from_cdr::<Detection2DArray>(&want).unwrap(), msg);
}

#[test]
fn cdr_round_trips_every_message() {
    let d3 = Detection3DArray {
        header: tiny_detection_array().header,
        detections: vec![Detection3D {
            header: Header::default(),
            results: tiny_detection_array().detections[0].results.clone(),
            bbox: BoundingBox3D {
                center: Pose::default(),
                size: Vector3 {
                    x: 0.1,
                    y: 0.2,
                    z: 0.3,
                },
            },
            id: "x".into(),
        }],
    };
    assert_eq!(
        from_cdr::<Detection3DArray>(&to_cdr(&d3).unwrap()).unwrap(),
        d3
    );
    let info = convert::camera_info_message(
        &Header::default(),
        &Camera::new(525.0, 520.0, 319.5, 239.5).unwrap(),
        640,
        480,
    );
    assert_eq!(
        from_cdr::<CameraInfo>(&to_cdr(&info).unwrap()).unwrap(),
        info
    );
    // A truncated payload is an error, not a panic.
    let bytes = to_cdr(&info).unwrap();
    assert!(from_cdr::<CameraInfo>(&bytes[..bytes.len() / 2]).is_err());
    assert!(from_cdr::<CameraInfo>(&bytes[..2]).is_err());
}

// ---------------------------------------------------------------------------------------
// Conversion
// ---------------------------------------------------------------------------------------

const MAX_PX: u64 = 1 << 22;

fn image(w: u32, h: u32, encoding: &str, step: u32, data: Vec<u8>) -> Image {
    Image {
        header: Header::default(),
        height: h,
        width: w,
        encoding: encoding.into(),
        is_bigendian: 0,
        step,
        data,
    }
}

fn info(w: u32, h: u32) -> CameraInfo {
    convert::camera_info_message(
        &Header::default(),
        &Camera::new(100.0, 110.0, 1.0, 0.5).unwrap(),
        w,
        h,
    )
}

#[test]
fn colour_encodings_with_row_padding() {
    // 2×2, step 8: 6 bytes of pixels + 2 of padding per row (0xEE must never be read).
    let rgb = image(
        2,
        2,
        "rgb8",
        8,
        vec![
            1, 2, 3, 4, 5, 6, 0xEE, 0xEE, //
            7, 8, 9, 10, 11, 12, 0xEE, 0xEE,
        ],
    );
    let out = convert::color_image(&rgb, MAX_PX).unwrap();
    assert_eq!(out.as_raw(), &vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
    let mut bgr = rgb.clone();
    bgr.encoding = "bgr8".into();
    let out = convert::color_image(&bgr, MAX_PX).unwrap();
    assert_eq!(out.as_raw(), &vec![3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
    // mono8, step 3 for 2 columns; the last row may omit its padding.
    let mono = image(2, 2, "mono8", 3, vec![10, 20, 0xEE, 30, 40]);
    let out = convert::color_image(&mono, MAX_PX).unwrap();
    assert_eq!(
        out.as_raw(),
        &vec![10, 10, 10, 20, 20, 20, 30, 30, 30, 40, 40, 40]
    );
    let g = Gray::from_rgb(&out);
    for (a, b) in g.data.iter().zip([10.0, 20.0, 30.0, 40.0]) {
        assert!((a - b).abs() < 1e-3, "grey {a} vs {b}");
    }
    let bgra = image(1, 1, "bgra8", 4, vec![3, 2, 1, 255]);
    assert_eq!(
        convert::color_image(&bgra, MAX_PX).unwrap().as_raw(),
        &vec![1, 2, 3]
    );
}

#[test]
fn depth_encodings_and_byte_order() {
    // 16UC1 millimetres: 1000 mm, 0 (missing), 2500 mm; step 8 for 3 columns (2 pad bytes).
    let mut d = image(
        3,
        1,
        "16UC1",
        8,
        vec![0xE8, 0x03, 0x00, 0x00, 0xC4, 0x09, 0xEE, 0xEE],
    );
    let m = convert::depth_image(&d, MAX_PX).unwrap();
    assert_eq!(m.data, vec![1.0, 0.0, 2.5]);
    d.is_bigendian = 1;
    d.data = vec![0x03, 0xE8, 0x00, 0x00, 0x09, 0xC4, 0xEE, 0xEE];
    assert_eq!(
        convert::depth_image(&d, MAX_PX).unwrap().data,
        vec![1.0, 0.0, 2.5]
    );
    // 32FC1 metres: 1.5, NaN (missing), 0.01 (below the sensor range: missing).
    let vals = [1.5f32, f32::NAN, 0.01];
    let le: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
    let be: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
    let mut f = image(3, 1, "32FC1", 12, le);
    assert_eq!(
        convert::depth_image(&f, MAX_PX).unwrap().data,
        vec![1.5, 0.0, 0.0]
    );
    f.is_bigendian = 1;
    f.data = be;
    assert_eq!(
        convert::depth_image(&f, MAX_PX).unwrap().data,
        vec![1.5, 0.0, 0.0]
    );
}

#[test]
fn bad_messages_are_error_values() {
    let color = image(2, 2, "rgb8", 6, vec![0; 12]);
    let depth = image(2, 2, "16UC1", 4, vec![0; 8]);
    let cam = info(2, 2);
    let ok = convert::frame(&color, Some(&depth), Some(&cam), MAX_PX).unwrap();
    assert_eq!(
        ok.frame.camera,
        Camera::new(100.0, 110.0, 1.0, 0.5).unwrap()
    );

    // Mismatched sizes.
    let wide = image(3, 2, "16UC1", 6, vec![0; 12]);
    assert!(matches!(
        convert::frame(&color, Some(&wide), Some(&cam), MAX_PX),
        Err(ConvertError::SizeMismatch { depth_w: 3, .. })
    ));
    // Unknown encodings.
    let yuv = image(2, 2, "yuv422", 4, vec![0; 8]);
    let e = convert::frame(&yuv, Some(&depth), Some(&cam), MAX_PX).unwrap_err();
    assert!(
        matches!(e, ConvertError::UnknownEncoding { what: "colour", .. }),
        "{e}"
    );
    assert!(e.to_string().contains("yuv422"), "{e}");
    let mono16 = image(2, 2, "mono16", 4, vec![0; 8]);
    assert!(matches!(
        convert::frame(&color, Some(&mono16), Some(&cam), MAX_PX),
        Err(ConvertError::UnknownEncoding { what: "depth", .. })
    ));
    // No camera info.
    assert_eq!(
        convert::frame(&color, Some(&depth), None, MAX_PX).unwrap_err(),
        ConvertError::MissingCameraInfo
    );
    // Camera info for another size; uncalibrated (all-zero k).
    assert!(matches!(
        convert::frame(&color, Some(&depth), Some(&info(4, 4)), MAX_PX),
        Err(ConvertError::CameraInfoSize { .. })
    ));
    // k all zero: the intrinsics come from p while p is set; with both zero (an
    // uncalibrated camera) the frame is refused.
    let mut zero = cam.clone();
    zero.k = [0.0; 9];
    assert!(convert::frame(&color, Some(&depth), Some(&zero), MAX_PX).is_ok());
    zero.p = [0.0; 12];
    assert!(matches!(
        convert::frame(&color, Some(&depth), Some(&zero), MAX_PX),
        Err(ConvertError::BadIntrinsics(_))
    ));
    // Short data, short step, empty, too large.
    let short = image(2, 2, "rgb8", 6, vec![0; 11]);
    assert!(matches!(
        convert::color_image(&short, MAX_PX),
        Err(ConvertError::DataTooShort {
            len: 11,
            need: 12,
            ..
        })
    ));
    let narrow = image(2, 2, "rgb8", 5, vec![0; 12]);
    assert!(matches!(
        convert::color_image(&narrow, MAX_PX),
        Err(ConvertError::StepTooSmall { step: 5, .. })
    ));
    assert!(matches!(
        convert::color_image(&image(0, 2, "rgb8", 0, vec![]), MAX_PX),
        Err(ConvertError::Empty { .. })
    ));
    assert!(matches!(
        convert::color_image(&color, 3),
        Err(ConvertError::TooLarge {
            pixels: 4,
            max: 3,
            ..
        })
    ));
    // A lying header (huge width, little data) is refused before any allocation.
    let liar = image(u32::MAX, u32::MAX, "16UC1", u32::MAX, vec![0; 4]);
    assert!(convert::depth_image(&liar, u64::MAX).is_err());
}

#[test]
fn intrinsics_come_from_p_when_it_is_set() {
    // A rectified stream: k is the raw camera's (fx 100, cx 3.5), p the rectified image's
    // (fx 90, fy 92, cx 3.0, cy 1.25, and a stereo baseline term that is not used).
    let mut ci = convert::camera_info_message(
        &Header::default(),
        &Camera::new(100.0, 100.0, 3.5, 1.5).unwrap(),
        8,
        4,
    );
    ci.p = [
        90.0, 0.0, 3.0, -4.5, 0.0, 92.0, 1.25, 0.0, 0.0, 0.0, 1.0, 0.0,
    ];
    let cam = convert::camera(&ci, 8, 4).unwrap();
    assert_eq!((cam.fx, cam.fy, cam.cx, cam.cy), (90.0, 92.0, 3.0, 1.25));
    // Binning applies to p as to k.
    ci.binning_x = 2;
    ci.binning_y = 2;
    let cam = convert::camera(&ci, 4, 2).unwrap();
    assert_eq!((cam.fx, cam.fy, cam.cx, cam.cy), (45.0, 46.0, 1.5, 0.625));
    // A driver that fills only k (p all zero): k.
    ci.binning_x = 0;
    ci.binning_y = 0;
    ci.p = [0.0; 12];
    let cam = convert::camera(&ci, 8, 4).unwrap();
    assert_eq!((cam.fx, cam.fy, cam.cx, cam.cy), (100.0, 100.0, 3.5, 1.5));
}

#[test]
fn depth_unit_scales_16uc1_only() {
    // 10000 steps of 0.1 mm = 1 m; 25000 = 2.5 m.
    let d = image(2, 1, "16UC1", 4, vec![0x10, 0x27, 0xA8, 0x61]);
    let tenth_mm = ReadOptions {
        max_pixels: MAX_PX,
        depth_unit_m: 1e-4,
    };
    let m = convert::depth_image_in(&d, &tenth_mm).unwrap();
    assert!((m.data[0] - 1.0).abs() < 1e-6 && (m.data[1] - 2.5).abs() < 1e-6);
    // The default is millimetres: 10 m and 25 m.
    let mm = convert::depth_image(&d, MAX_PX).unwrap();
    assert!((mm.data[0] - 10.0).abs() < 1e-4 && (mm.data[1] - 25.0).abs() < 1e-4);
    // 32FC1 is metres whatever the unit.
    let f = image(1, 1, "32FC1", 4, 1.5f32.to_le_bytes().to_vec());
    assert_eq!(
        convert::depth_image_in(&f, &tenth_mm).unwrap().data,
        vec![1.5]
    );
    // A unit that is not a positive number is an error value, not NaN depth.
    for bad in [0.0, -1e-3, f32::NAN, f32::INFINITY] {
        let opts = ReadOptions {
            max_pixels: MAX_PX,
            depth_unit_m: bad,
        };
        assert!(matches!(
            convert::depth_image_in(&d, &opts),
            Err(ConvertError::BadDepthUnit(_))
        ));
    }
}

#[test]
fn camera_info_binning_and_roi() {
    // Full 8×4 sensor, fx 100, cx 3.5; binned by 2 → a 4×2 image with fx 50, cx 1.75.
    let mut ci = convert::camera_info_message(
        &Header::default(),
        &Camera::new(100.0, 100.0, 3.5, 1.5).unwrap(),
        8,
        4,
    );
    ci.binning_x = 2;
    ci.binning_y = 2;
    let cam = convert::camera(&ci, 4, 2).unwrap();
    assert_eq!((cam.fx, cam.fy, cam.cx, cam.cy), (50.0, 50.0, 1.75, 0.75));
    // A 4×2 ROI at (2, 1), no binning: the principal point shifts by the offset.
    ci.binning_x = 0;
    ci.binning_y = 0;
    ci.roi = RegionOfInterest {
        x_offset: 2,
        y_offset: 1,
        height: 2,
        width: 4,
        do_rectify: false,
    };
    let cam = convert::camera(&ci, 4, 2).unwrap();
    assert_eq!((cam.cx, cam.cy), (1.5, 0.5));
    assert!(convert::camera(&ci, 8, 4).is_err());
}

// ---------------------------------------------------------------------------------------
// Matcher and slot
// ---------------------------------------------------------------------------------------

fn stamped_image(ms: i64) -> Image {
    let mut i = image(1, 1, "mono8", 1, vec![0]);
    i.header.stamp = Time::from_nanos(ms * 1_000_000);
    i
}

fn stamped_info(ms: i64) -> CameraInfo {
    let mut c = info(1, 1);
    c.header.stamp = Time::from_nanos(ms * 1_000_000);
    c
}

#[test]
fn matcher_pairs_within_the_slop_only() {
    let mut m = FrameMatcher::new(Duration::from_millis(10));
    assert!(m.push_color(stamped_image(1000)).is_none());
    assert!(m.push_info(stamped_info(1000)).is_none());
    // Depth 15 ms off: outside the slop.
    assert!(m.push_depth(stamped_image(1015)).is_none());
    // A newer depth 8 ms off: inside. The older depth was never matched.
    let f = m.push_depth(stamped_image(1008)).expect("a match");
    assert_eq!(f.stamp(), Time::from_nanos(1_000_000_000));
    assert_eq!(f.depth.header.stamp, Time::from_nanos(1_008_000_000));
    assert_eq!(m.stats().matched, 1);
    assert_eq!(m.stats().unmatched, 1);
    // Exactly the slop apart still matches (newest − oldest ≤ slop).
    assert!(m.push_color(stamped_image(2000)).is_none());
    assert!(m.push_depth(stamped_image(2010)).is_none());
    assert!(m.push_info(stamped_info(1990)).is_none(), "20 ms spread");
    assert!(m.push_info(stamped_info(2005)).is_some());
}

#[test]
fn matcher_uses_each_message_once_and_keeps_the_latest() {
    let mut m = FrameMatcher::new(Duration::from_millis(5));
    m.push_color(stamped_image(0));
    m.push_depth(stamped_image(0));
    assert!(m.push_info(stamped_info(0)).is_some());
    // The matched messages are gone: a new colour alone matches nothing.
    assert!(m.push_color(stamped_image(1)).is_none());
    assert!(m.push_info(stamped_info(1)).is_none());
    // Colour runs ahead: 33, 66 replace 1 (two unmatched), depth 66 then matches 66.
    assert!(m.push_color(stamped_image(33)).is_none());
    assert!(m.push_color(stamped_image(66)).is_none());
    assert!(m.push_info(stamped_info(66)).is_none());
    let f = m.push_depth(stamped_image(66)).expect("match at 66");
    assert_eq!(f.stamp(), Time::from_nanos(66_000_000));
    assert_eq!(m.stats().matched, 2);
    assert_eq!(m.stats().unmatched, 3, "colour 1, colour 33, info 1");
}

fn matched(ms: i64) -> MatchedFrame {
    MatchedFrame {
        color: stamped_image(ms),
        depth: stamped_image(ms),
        info: stamped_info(ms),
    }
}

#[test]
fn slot_keeps_only_the_latest_frame_and_counts_the_dropped() {
    let slot = LatestSlot::new();
    assert!(slot.take().is_none());
    assert!(!slot.put(matched(0)));
    assert_eq!(slot.take().unwrap().stamp(), Time::from_nanos(0));
    // A detection is running: five frames arrive, four are replaced before it takes one.
    for i in 1..=5 {
        let replaced = slot.put(matched(i * 33));
        assert_eq!(replaced, i > 1);
    }
    assert_eq!(slot.dropped(), 4);
    assert_eq!(slot.take().unwrap().stamp(), Time::from_nanos(165_000_000));
    assert!(slot.take().is_none());
    // The async side wakes on a put made before it waited.
    slot.put(matched(200));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let f = rt.block_on(async { tokio::time::timeout(Duration::from_secs(2), slot.next()).await });
    assert_eq!(f.unwrap().stamp(), Time::from_nanos(200_000_000));
}

// ---------------------------------------------------------------------------------------
// A synthetic frame through conversion and detection (no network)
// ---------------------------------------------------------------------------------------

fn fixture_registry() -> Registry {
    Registry::load_paths(&[Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/models")])
        .expect("fixture model")
}

/// The README's "Try it" frame: `synth --frames 1 --seed 13`.
fn synth_frame() -> (SynthFrame, Camera) {
    let cfg = SynthConfig {
        seed: 13,
        ..SynthConfig::default()
    };
    (generate(&cfg, 1).remove(0), cfg.camera)
}

/// The frame as a camera driver would publish it: rgb8, 16UC1 millimetres, its camera info.
fn synth_messages(stamp: Time) -> MatchedFrame {
    let (s, cam) = synth_frame();
    let header = Header {
        stamp,
        frame_id: "camera_color_optical_frame".into(),
    };
    MatchedFrame {
        color: convert::rgb_message(&header, &s.rgb),
        depth: convert::depth_16uc1_message(&header, &s.depth),
        info: convert::camera_info_message(&header, &cam, s.rgb.width(), s.rgb.height()),
    }
}

fn windows() -> DetectParams {
    DetectParams {
        search: SearchMode::Windows,
        max_detections: 3,
        ..DetectParams::default()
    }
}

fn opts(overlay: bool) -> depthprior::ros2::FrameOptions {
    depthprior::ros2::FrameOptions {
        read: ReadOptions::new(MAX_PX),
        overlay,
        markers: overlay,
    }
}

/// The README's answer for this frame: `box` 0.874 at x 44–125, y 70–151.
fn assert_readme_box(d: &Detection2D) {
    let h = &d.results[0].hypothesis;
    assert_eq!(h.class_id, "box");
    assert!((h.score - 0.874).abs() < 0.01, "score {}", h.score);
    let b = &d.bbox;
    let got = BBox::from_xywh(
        (b.center.position.x - b.size_x / 2.0) as f32,
        (b.center.position.y - b.size_y / 2.0) as f32,
        b.size_x as f32,
        b.size_y as f32,
    );
    let want = BBox::new(44.0, 70.0, 125.0, 151.0);
    assert!(got.iou(&want) > 0.9, "box {got:?}");
}

#[test]
fn a_synthetic_frame_gives_the_readme_detection() {
    let reg = fixture_registry();
    let det: depthprior::engine::DetectFn = Arc::new(detect);
    let stamp = Time {
        sec: 42,
        nanosec: 7,
    };
    let m = synth_messages(stamp);
    let out = process_frame(&reg, &det, &m, &windows(), &opts(true), None).expect("frame");
    let d2 = &out.detections_2d;
    assert_eq!(d2.header.stamp, stamp);
    assert_eq!(d2.header.frame_id, "camera_color_optical_frame");
    assert!(!d2.detections.is_empty());
    assert_readme_box(&d2.detections[0]);
    // The same answer as the detector on the frame built directly (16-bit mm depth).
    let (s, cam) = synth_frame();
    let mm = Depth::from_metres(
        s.depth.width,
        s.depth.height,
        s.depth
            .data
            .iter()
            .map(|z| (z * 1000.0).round() / 1000.0)
            .collect(),
    );
    let frame = Frame::new(Gray::from_rgb(&s.rgb), Some(mm), cam).unwrap();
    let direct = detect(&reg, &[], &frame, &windows()).unwrap();
    assert_eq!(direct.detections.len(), d2.detections.len());
    for (a, b) in direct.detections.iter().zip(&d2.detections) {
        assert_eq!(a.score as f64, b.results[0].hypothesis.score);
        assert_eq!(a.bbox.center().0 as f64, b.bbox.center.position.x);
    }
    // 3D: every detection with depth, at its 3D position, ids pairing with the 2D ones.
    let d3 = &out.detections_3d;
    assert!(!d3.detections.is_empty());
    for d in &d3.detections {
        let i: usize = d.id.parse().unwrap();
        let p = direct.detections[i].position_m.unwrap();
        assert_eq!(d.bbox.center.position.z, p[2] as f64);
        assert!(d.bbox.size.x > 0.0 && d.bbox.size.y > 0.0);
        assert!(d.bbox.center.position.z > 0.0);
    }
    // The overlay: rgb8, the frame's size, not the input.
    let ov = out.overlay.expect("overlay");
    assert_eq!(
        (ov.width, ov.height, ov.encoding.as_str()),
        (640, 480, "rgb8")
    );
    assert_eq!(ov.data.len(), 640 * 480 * 3);
    assert_ne!(ov.data, m.color.data);
    // A broken frame is an error value.
    let mut bad = m.clone();
    bad.depth.encoding = "mono16".into();
    assert!(process_frame(&reg, &det, &bad, &windows(), &opts(false), None).is_err());
}

/// With a tracker, each detection's id is its track's: the same objects in the next frames
/// keep their ids (in 2D and 3D alike), whatever the array order.
#[test]
fn tracked_ids_stay_with_the_objects_across_frames() {
    use depthprior::detect::track::{TrackParams, Tracker};
    let reg = fixture_registry();
    let det: depthprior::engine::DetectFn = Arc::new(detect);
    let mut tracker = Tracker::new(TrackParams::default());
    let mut first: Option<Vec<(String, String)>> = None;
    for k in 0..3 {
        let m = synth_messages(Time {
            sec: 50 + k,
            nanosec: 0,
        });
        let out = process_frame(&reg, &det, &m, &windows(), &opts(false), Some(&mut tracker))
            .expect("frame");
        let ids: Vec<(String, String)> = out
            .detections_2d
            .detections
            .iter()
            .map(|d| (d.id.clone(), format!("{:.1}", d.bbox.center.position.x)))
            .collect();
        assert!(!ids.is_empty());
        let mut unique: Vec<&String> = ids.iter().map(|(i, _)| i).collect();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), ids.len(), "{ids:?}");
        for d in &out.detections_3d.detections {
            assert!(
                ids.iter().any(|(i, _)| i == &d.id),
                "3D id {} not in 2D",
                d.id
            );
        }
        match &first {
            None => {
                // Fresh tracks: 1, 2, 3, … in score order.
                let want: Vec<String> = (1..=ids.len()).map(|i| i.to_string()).collect();
                assert_eq!(ids.iter().map(|(i, _)| i.clone()).collect::<Vec<_>>(), want);
                first = Some(ids);
            }
            Some(f) => assert_eq!(&ids, f, "frame {k}"),
        }
    }
}

// ---------------------------------------------------------------------------------------
// In-process DDS loopback: node under test + a publisher/subscriber node
// ---------------------------------------------------------------------------------------

#[test]
fn loopback_publisher_to_node_to_subscriber() {
    use futures_util::StreamExt;
    use ros2_client::dds::{Context, ContextOptions, Publisher, Subscription};
    use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions};

    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("DEPTHPRIOR_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("depthprior=info")),
        )
        .with_test_writer()
        .try_init();
    // A domain of its own, so that no other DDS traffic on this machine interferes.
    let domain = 100 + (std::process::id() % 100) as u16;
    let topics = Topics {
        color: "/loopback/color".into(),
        depth: "/loopback/depth".into(),
        camera_info: "/loopback/camera_info".into(),
        detections_2d: "/loopback/detections_2d".into(),
        detections_3d: "/loopback/detections_3d".into(),
        overlay: "/loopback/overlay".into(),
        markers: "/loopback/markers".into(),
    };
    let cfg = NodeConfig {
        domain_id: domain,
        topics: topics.clone(),
        params: windows(),
        ..NodeConfig::default()
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async move {
        let reg = fixture_registry();
        let engine = Arc::new(Engine::new(
            reg.clone(),
            Arc::new(move || Ok(reg.clone())),
            Arc::new(detect),
            depthprior::engine::WorkerPool::new(2).unwrap(),
        ));
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let (up_tx, up_rx) = tokio::sync::oneshot::channel();
        let node = tokio::spawn(depthprior::ros2::run(
            engine,
            cfg,
            async move {
                let _ = stop_rx.await;
            },
            move |h| {
                let _ = up_tx.send(h);
            },
        ));
        let handle = up_rx.await.expect("node started");

        // The other side: publishes the camera, subscribes to the detections.
        let ctx = Context::with_options(ContextOptions::new().domain_id(domain)).unwrap();
        let mut peer = ctx
            .new_node(NodeName::new("/", "synth_camera").unwrap(), NodeOptions::new())
            .unwrap();
        let qos = Qos::RELIABLE.profile();
        let topic = |name: &str, pkg: &str, ty: &str| {
            peer.create_topic(&Name::parse(name).unwrap(), MessageTypeName::new(pkg, ty), &qos)
                .unwrap()
        };
        let (ct, dt, it, d2t) = (
            topic(&topics.color, "sensor_msgs", "Image"),
            topic(&topics.depth, "sensor_msgs", "Image"),
            topic(&topics.camera_info, "sensor_msgs", "CameraInfo"),
            topic(&topics.detections_2d, "vision_msgs", "Detection2DArray"),
        );
        let color_p: Publisher<Image> = peer.create_publisher(&ct, None).unwrap();
        let depth_p: Publisher<Image> = peer.create_publisher(&dt, None).unwrap();
        let info_p: Publisher<CameraInfo> = peer.create_publisher(&it, None).unwrap();
        let det_s: Subscription<Detection2DArray> = peer.create_subscription(&d2t, None).unwrap();
        let spin = tokio::spawn(peer.spinner().unwrap().spin());

        let t0 = Instant::now();
        let mut sent = Vec::new();
        let mut stream = Box::pin(det_s.async_stream());
        let mut received = None;
        // Publish a frame every 300 ms (new stamps) until detections come back, or 60 s.
        for k in 0..200u32 {
            let stamp = Time {
                sec: 1000 + k as i32,
                nanosec: 0,
            };
            let m = synth_messages(stamp);
            sent.push(stamp);
            color_p.async_publish(m.color).await.unwrap();
            depth_p.async_publish(m.depth).await.unwrap();
            info_p.async_publish(m.info).await.unwrap();
            tracing::info!(sec = stamp.sec, "loopback: synthetic frame published");
            if let Ok(Some(r)) = tokio::time::timeout(Duration::from_millis(300), stream.next()).await {
                received = Some(r.expect("a Detection2DArray").0);
                break;
            }
            if t0.elapsed() > Duration::from_secs(60) {
                break;
            }
        }
        let stats = &handle.stats;
        let got = received.unwrap_or_else(|| {
            panic!(
                "no Detection2DArray within 60 s over DDS loopback (frames sent {}, matched by the node {}, published {}, failed {})",
                sent.len(),
                stats.matched.load(Ordering::Relaxed),
                stats.published.load(Ordering::Relaxed),
                stats.failed.load(Ordering::Relaxed),
            )
        });
        tracing::info!(
            sec = got.header.stamp.sec,
            detections = got.detections.len(),
            best = %got.detections.first().map(|d| format!("{} {:.3}", d.results[0].hypothesis.class_id, d.results[0].hypothesis.score)).unwrap_or_default(),
            "loopback: Detection2DArray received"
        );
        assert!(sent.contains(&got.header.stamp), "stamp {:?} was never sent", got.header.stamp);
        assert_eq!(got.header.frame_id, "camera_color_optical_frame");
        assert!(!got.detections.is_empty());
        assert_readme_box(&got.detections[0]);
        // The node offers no parameter services (ros2-client serves them only in Fast DDS's
        // request mapping, which a Cyclone DDS client's requests fail to deserialise in):
        // the peer discovers the node's writers, and no `rq/.../*_parametersRequest` or
        // `rr/.../*_parametersReply` topic.
        let wanted = format!("rt{}", topics.detections_3d);
        let t1 = Instant::now();
        let names = loop {
            let names: Vec<String> = ctx.discovered_topics().into_iter().map(|t| t.name).collect();
            if names.contains(&wanted) || t1.elapsed() > Duration::from_secs(10) {
                break names;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        assert!(names.contains(&wanted), "{wanted} not discovered among {names:?}");
        // The control: the peer node keeps ros2-client's default, and its services are seen.
        assert!(
            names.iter().any(|n| n == "rq/synth_camera/list_parametersRequest"),
            "the peer's own parameter services were not discovered: {names:?}"
        );
        let services: Vec<&String> = names
            .iter()
            .filter(|n| n.contains("/depthprior/") && n.contains("parameters"))
            .collect();
        assert!(services.is_empty(), "the node offers parameter services: {services:?}");
        let _ = stop_tx.send(());
        node.await.unwrap().unwrap();
        // The node counts a frame as published after all its topics are sent, so the
        // subscriber can hold the 2D array before the count moves: read it once the node
        // has stopped (a CI run once failed here with the detections already received).
        assert!(stats.published.load(Ordering::Relaxed) >= 1);
        assert_eq!(stats.failed.load(Ordering::Relaxed), 0);
        spin.abort();
    });
}

// ---------------------------------------------------------------------------------------
// The binary: quiet by default, and a clean stop
// ---------------------------------------------------------------------------------------

/// `depthprior ros2` started and stopped with SIGTERM logs only its own lines at the default
/// filter: no RustDDS chatter, and no ERROR lines on the way down (issue 28: about 115 lines
/// per frame, and a dozen "Cannot remove Reader/Writer" errors at SIGTERM, before).
#[test]
fn the_node_is_quiet_by_default_and_stops_cleanly() {
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    let domain = 200 + (std::process::id() % 30) as u16;
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/models");
    let mut child = Command::new(env!("CARGO_BIN_EXE_depthprior"))
        .args(["ros2", "--workers", "1", "--models"])
        .arg(&models)
        .env("ROS_DOMAIN_ID", domain.to_string())
        .env_remove("DEPTHPRIOR_LOG")
        .env("NO_COLOR", "1")
        // The log goes to stdout (tracing-subscriber's default), as the server's does.
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start depthprior ros2");
    let out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut lines = Vec::new();
    let t0 = Instant::now();
    while !lines.iter().any(|l: &String| l.contains("ros2 node up")) {
        match rx.recv_timeout(Duration::from_secs(1)) {
            Ok(l) => lines.push(l),
            Err(_) if t0.elapsed() > Duration::from_secs(60) => {
                let _ = child.kill();
                panic!("the node did not come up within 60 s: {lines:#?}");
            }
            Err(_) => {}
        }
    }
    // Let discovery run a little (its events were the chatter), then SIGTERM.
    std::thread::sleep(Duration::from_secs(2));
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let exit = child.wait().expect("wait");
    reader.join().unwrap();
    lines.extend(rx.try_iter());
    assert!(exit.success(), "exit {exit:?}: {lines:#?}");
    assert!(
        lines.iter().any(|l| l.contains("ros2 node stopped")),
        "{lines:#?}"
    );
    let noisy: Vec<&String> = lines
        .iter()
        .filter(|l| l.contains("ERROR") || l.contains("rustdds"))
        .collect();
    assert!(noisy.is_empty(), "unexpected lines: {noisy:#?}");
    // models loaded, (ROS_DISTRO warning), node up, SIGTERM received, node stopped.
    assert!(lines.len() <= 6, "{} lines: {lines:#?}", lines.len());
}

/// The tracking flags are checked at start-up, before any model or DDS work: each bad value
/// is refused with its flag and range named.
#[test]
fn bad_tracking_flags_are_refused_by_name() {
    use std::process::Command;
    for (arg, needle) in [
        ("--track-gate-size-fraction=-0.5", "[0, 10]"),
        ("--track-gate-size-fraction=11", "[0, 10]"),
        ("--track-gate-size-fraction=NaN", "[0, 10]"),
        ("--track-gate-m=0", "positive"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_depthprior"))
            .args(["ros2", arg])
            .output()
            .expect("run depthprior ros2");
        let text = String::from_utf8_lossy(&out.stderr).to_string()
            + &String::from_utf8_lossy(&out.stdout);
        assert!(!out.status.success(), "{arg}: {text}");
        let flag = arg.split('=').next().unwrap();
        assert!(
            text.contains(flag) && text.contains(needle),
            "{arg}: {text}"
        );
    }
}
