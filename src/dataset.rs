//! COCO-with-depth datasets: reader and writer (layout in `../shared/data/README.md`).
//!
//! ```text
//! <root>/annotations.json
//! <root>/rgb/<name>.png     8-bit RGB
//! <root>/depth/<name>.png   16-bit grey; 0 = missing; metres = value × depth_scale
//! <root>/mask/<name>.png    optional 8-bit instance map; an annotation's mask_value names its pixels
//! ```
//!
//! This module and `model` are the only places that read and write dataset files. Unknown JSON
//! fields are tolerated and kept (in the `extra` maps) so that a read-then-write round trip loses
//! nothing.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::geometry::{BBox, Camera, CameraError};
use crate::raster::decode::{decode_depth, decode_image, DecodeError, DepthSpec, Limits};
use crate::raster::{Depth, Frame, FrameError, Gray};

/// The annotation file inside a dataset folder.
pub const ANNOTATIONS_FILE: &str = "annotations.json";

/// Why a dataset could not be read or written. Every message names the file and the field.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// `annotations.json` is not valid JSON of the expected shape.
    #[error("{path}: bad JSON: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What serde_json said (it names the field, line and column).
        source: serde_json::Error,
    },
    /// An annotation names an image id that is not in `images`.
    #[error("{path}: annotations[id={annotation_id}].image_id = {image_id} names no image")]
    UnknownImage {
        /// The annotation file.
        path: PathBuf,
        /// The annotation.
        annotation_id: u64,
        /// The missing image id.
        image_id: u64,
    },
    /// An annotation names a category id that is not in `categories`.
    #[error(
        "{path}: annotations[id={annotation_id}].category_id = {category_id} names no category"
    )]
    UnknownCategory {
        /// The annotation file.
        path: PathBuf,
        /// The annotation.
        annotation_id: u64,
        /// The missing category id.
        category_id: u32,
    },
    /// A box with a non-finite or negative coordinate.
    #[error("{path}: annotations[id={annotation_id}].bbox = {bbox:?}: every value must be finite and >= 0")]
    BadBBox {
        /// The annotation file.
        path: PathBuf,
        /// The annotation.
        annotation_id: u64,
        /// The box as read, `[x, y, w, h]`.
        bbox: [f32; 4],
    },
    /// Two entries of one list share an id.
    #[error("{path}: {list} id {id} appears more than once")]
    DuplicateId {
        /// The annotation file.
        path: PathBuf,
        /// `images`, `annotations` or `categories`.
        list: &'static str,
        /// The repeated id.
        id: u64,
    },
    /// A file name that is absolute or climbs out of the dataset folder.
    #[error("{path}: images[id={image_id}].{field} = {value:?} must be a relative path inside the dataset")]
    BadFileName {
        /// The annotation file.
        path: PathBuf,
        /// The image.
        image_id: u64,
        /// `file_name`, `depth_file` or `mask_file`.
        field: &'static str,
        /// The name as read.
        value: String,
    },
    /// An image record with a zero width or height, or a bad depth scale.
    #[error("{path}: images[id={image_id}].{field} = {value}: {why}")]
    BadImageRecord {
        /// The annotation file.
        path: PathBuf,
        /// The image.
        image_id: u64,
        /// The field.
        field: &'static str,
        /// Its value, as text.
        value: String,
        /// What is wrong.
        why: &'static str,
    },
    /// Bad pinhole intrinsics in an image record.
    #[error("images[id={image_id}].intrinsics: {source}")]
    BadIntrinsics {
        /// The image.
        image_id: u64,
        /// Which parameter is wrong.
        source: CameraError,
    },
    /// A colour or depth file that could not be decoded.
    #[error("{path}: {source}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        source: DecodeError,
    },
    /// A mask file that could not be decoded, or is not 8-bit grey.
    #[error("{path}: mask: {message}")]
    Mask {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A decoded file whose size differs from its image record.
    #[error(
        "{path}: decoded size {got_w}x{got_h} but images[id={image_id}] says {want_w}x{want_h}"
    )]
    SizeMismatch {
        /// The file.
        path: PathBuf,
        /// The image.
        image_id: u64,
        /// Decoded width.
        got_w: u32,
        /// Decoded height.
        got_h: u32,
        /// Declared width.
        want_w: u32,
        /// Declared height.
        want_h: u32,
    },
    /// The frame could not be assembled.
    #[error("images[id={image_id}]: {source}")]
    Frame {
        /// The image.
        image_id: u64,
        /// Why.
        source: FrameError,
    },
    /// A frame name for the writer that is not a plain file stem.
    #[error("frame name {name:?} must be non-empty and contain only [A-Za-z0-9_.-], not starting with '.'")]
    BadFrameName {
        /// The name given.
        name: String,
    },
    /// A frame name given twice to the writer.
    #[error("frame name {name:?} written twice")]
    DuplicateFrameName {
        /// The name given.
        name: String,
    },
    /// A depth that does not fit a 16-bit PNG at the chosen scale.
    #[error("frame {name:?}: depth {metres} m at depth_scale {depth_scale} exceeds 65535 units")]
    DepthOutOfRange {
        /// The frame.
        name: String,
        /// The offending depth.
        metres: f32,
        /// Metres per unit.
        depth_scale: f32,
    },
    /// A bad argument to the writer (sizes disagree, bad scale, unknown category).
    #[error("frame {name:?}: {message}")]
    BadFrame {
        /// The frame.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// A PNG could not be encoded.
    #[error("{path}: encode: {source}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        source: image::ImageError,
    },
}

/// Shorthand for this module's results.
pub type Result<T> = std::result::Result<T, DatasetError>;

/// One class of the shared taxonomy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Category {
    /// Shared taxonomy id (1 box, 3 bowl, 4 mug, ...).
    pub id: u32,
    /// Class name.
    pub name: String,
    /// Unknown fields (for example `supercategory`), kept for round trips.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Category {
    /// A category with no extra fields.
    pub fn new(id: u32, name: &str) -> Category {
        Category {
            id,
            name: name.to_string(),
            extra: Default::default(),
        }
    }
}

/// Pinhole intrinsics in pixels, as stored in JSON.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
}

impl From<Camera> for Intrinsics {
    fn from(c: Camera) -> Self {
        Intrinsics {
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
        }
    }
}

/// One frame of a dataset.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct ImageRecord {
    /// Image id (unique in the dataset).
    pub id: u64,
    /// Colour file, relative to the dataset root (`rgb/<name>.png`).
    pub file_name: String,
    /// Depth file, relative to the root, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_file: Option<String>,
    /// Metres per depth unit; `None` = 0.001.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_scale: Option<f32>,
    /// Columns, pixels.
    pub width: u32,
    /// Rows, pixels.
    pub height: u32,
    /// Pinhole intrinsics; `None` = [`Camera::kinect_default`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<Intrinsics>,
    /// Instance-mask file, relative to the root, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask_file: Option<String>,
    /// Stereo baseline, metres: when set, the depth file holds disparity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub baseline_m: Option<f32>,
    /// Unknown fields (for example `subset`, `source_file`), kept for round trips.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl ImageRecord {
    /// The file stem of the colour file (`rgb/learn0.png` → `learn0`).
    pub fn name(&self) -> &str {
        let f = self.file_name.rsplit('/').next().unwrap_or(&self.file_name);
        f.rsplit_once('.').map(|(s, _)| s).unwrap_or(f)
    }

    /// The camera of this frame: its intrinsics, or the Kinect default for its size.
    pub fn camera(&self) -> Result<Camera> {
        match self.intrinsics {
            Some(k) => {
                Camera::new(k.fx, k.fy, k.cx, k.cy).map_err(|source| DatasetError::BadIntrinsics {
                    image_id: self.id,
                    source,
                })
            }
            None => Ok(Camera::kinect_default(
                self.width as usize,
                self.height as usize,
            )),
        }
    }
}

/// One labelled box.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct Annotation {
    /// Annotation id (unique in the dataset).
    pub id: u64,
    /// The image it belongs to.
    pub image_id: u64,
    /// Its class.
    pub category_id: u32,
    /// COCO `[x, y, width, height]`, pixels.
    pub bbox: [f32; 4],
    /// Object area, square pixels (mask pixel count when there is a mask).
    #[serde(default)]
    pub area: f32,
    /// COCO crowd flag.
    #[serde(default)]
    pub iscrowd: u8,
    /// The labeller doubted this box; evaluation ignores it (VOC "difficult").
    #[serde(default)]
    pub suspect: bool,
    /// The value of this object's pixels in the image's mask.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask_value: Option<u32>,
    /// Number of visible pieces (> 1 when occlusion split the object).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_parts: Option<u32>,
    /// Unknown fields, kept for round trips.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

impl Annotation {
    /// The box as `xyxy`.
    pub fn bbox(&self) -> BBox {
        let [x, y, w, h] = self.bbox;
        BBox::from_xywh(x, y, w, h)
    }
}

#[derive(Serialize, Deserialize)]
struct CocoFile {
    #[serde(default)]
    info: serde_json::Value,
    categories: Vec<Category>,
    images: Vec<ImageRecord>,
    annotations: Vec<Annotation>,
    #[serde(flatten)]
    extra: serde_json::Map<String, serde_json::Value>,
}

/// A COCO-with-depth dataset held in memory (annotations only; pixels are read on demand).
#[derive(Clone, Debug)]
pub struct Dataset {
    /// The folder holding `annotations.json`.
    pub root: PathBuf,
    /// The `info` object, verbatim.
    pub info: serde_json::Value,
    /// Classes.
    pub categories: Vec<Category>,
    /// Frames.
    pub images: Vec<ImageRecord>,
    /// Boxes.
    pub annotations: Vec<Annotation>,
    by_image: HashMap<u64, Vec<usize>>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn is_safe_relative(name: &str) -> bool {
    let p = Path::new(name);
    !name.is_empty()
        && p.components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

impl Dataset {
    /// Read `<dir>/annotations.json` and check it: ids unique, every annotation pointing at a
    /// known image and category, every box finite and non-negative, file names inside `dir`.
    pub fn load(dir: impl AsRef<Path>) -> Result<Dataset> {
        let root = dir.as_ref().to_path_buf();
        let path = root.join(ANNOTATIONS_FILE);
        let bytes = std::fs::read(&path).map_err(io_err(&path))?;
        let coco: CocoFile =
            serde_json::from_slice(&bytes).map_err(|source| DatasetError::Json {
                path: path.clone(),
                source,
            })?;
        Dataset::from_parts(
            root,
            coco.info,
            coco.categories,
            coco.images,
            coco.annotations,
        )
        .map_err(|e| match e {
            // from_parts names no file; attach annotations.json.
            e @ (DatasetError::UnknownImage { .. }
            | DatasetError::UnknownCategory { .. }
            | DatasetError::BadBBox { .. }
            | DatasetError::DuplicateId { .. }
            | DatasetError::BadFileName { .. }
            | DatasetError::BadImageRecord { .. }) => with_path(e, &path),
            e => e,
        })
    }

    /// A dataset from its parts, after the same checks as [`Dataset::load`].
    pub fn from_parts(
        root: PathBuf,
        info: serde_json::Value,
        categories: Vec<Category>,
        images: Vec<ImageRecord>,
        annotations: Vec<Annotation>,
    ) -> Result<Dataset> {
        let path = PathBuf::new();
        let mut seen = BTreeSet::new();
        for c in &categories {
            if !seen.insert(c.id as u64) {
                return Err(DatasetError::DuplicateId {
                    path,
                    list: "categories",
                    id: c.id as u64,
                });
            }
        }
        let mut seen = BTreeSet::new();
        for im in &images {
            if !seen.insert(im.id) {
                return Err(DatasetError::DuplicateId {
                    path,
                    list: "images",
                    id: im.id,
                });
            }
            for (field, value) in [
                ("file_name", Some(&im.file_name)),
                ("depth_file", im.depth_file.as_ref()),
                ("mask_file", im.mask_file.as_ref()),
            ] {
                if let Some(v) = value {
                    if !is_safe_relative(v) {
                        return Err(DatasetError::BadFileName {
                            path,
                            image_id: im.id,
                            field,
                            value: v.clone(),
                        });
                    }
                }
            }
            for (field, v) in [("width", im.width), ("height", im.height)] {
                if v == 0 {
                    return Err(DatasetError::BadImageRecord {
                        path,
                        image_id: im.id,
                        field,
                        value: v.to_string(),
                        why: "must be > 0",
                    });
                }
            }
            for (field, v) in [
                ("depth_scale", im.depth_scale),
                ("baseline_m", im.baseline_m),
            ] {
                if let Some(v) = v {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(DatasetError::BadImageRecord {
                            path,
                            image_id: im.id,
                            field,
                            value: v.to_string(),
                            why: "must be a finite number > 0",
                        });
                    }
                }
            }
        }
        let cats: BTreeSet<u32> = categories.iter().map(|c| c.id).collect();
        let image_ids: BTreeSet<u64> = images.iter().map(|im| im.id).collect();
        let mut seen = BTreeSet::new();
        let mut by_image: HashMap<u64, Vec<usize>> = HashMap::new();
        for (i, a) in annotations.iter().enumerate() {
            if !seen.insert(a.id) {
                return Err(DatasetError::DuplicateId {
                    path,
                    list: "annotations",
                    id: a.id,
                });
            }
            if !image_ids.contains(&a.image_id) {
                return Err(DatasetError::UnknownImage {
                    path,
                    annotation_id: a.id,
                    image_id: a.image_id,
                });
            }
            if !cats.contains(&a.category_id) {
                return Err(DatasetError::UnknownCategory {
                    path,
                    annotation_id: a.id,
                    category_id: a.category_id,
                });
            }
            if a.bbox.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(DatasetError::BadBBox {
                    path,
                    annotation_id: a.id,
                    bbox: a.bbox,
                });
            }
            by_image.entry(a.image_id).or_default().push(i);
        }
        Ok(Dataset {
            root,
            info,
            categories,
            images,
            annotations,
            by_image,
        })
    }

    /// The class name of a category id.
    pub fn class_name(&self, category_id: u32) -> Option<&str> {
        self.categories
            .iter()
            .find(|c| c.id == category_id)
            .map(|c| c.name.as_str())
    }

    /// The category id of a class name.
    pub fn category_id(&self, name: &str) -> Option<u32> {
        self.categories
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.id)
    }

    /// The image record with this id.
    pub fn image(&self, image_id: u64) -> Option<&ImageRecord> {
        self.images.iter().find(|im| im.id == image_id)
    }

    /// The annotations of one image, in file order.
    pub fn annotations_of(&self, image_id: u64) -> Vec<&Annotation> {
        self.by_image
            .get(&image_id)
            .map(|ix| ix.iter().map(|&i| &self.annotations[i]).collect())
            .unwrap_or_default()
    }

    /// Ground-truth boxes of one class in one image, each with its `suspect` flag.
    /// An unknown class name gives no boxes.
    pub fn gt_boxes(&self, image_id: u64, category: &str) -> Vec<(BBox, bool)> {
        let Some(cid) = self.category_id(category) else {
            return Vec::new();
        };
        self.annotations_of(image_id)
            .into_iter()
            .filter(|a| a.category_id == cid)
            .map(|a| (a.bbox(), a.suspect))
            .collect()
    }

    /// Box counts per class name (all annotations, suspect included).
    pub fn class_counts(&self) -> BTreeMap<String, usize> {
        let mut m = BTreeMap::new();
        for a in &self.annotations {
            let name = self.class_name(a.category_id).unwrap_or("?").to_string();
            *m.entry(name).or_insert(0) += 1;
        }
        m
    }

    fn read(&self, rel: &str) -> Result<(PathBuf, Vec<u8>)> {
        let p = self.root.join(rel);
        let bytes = std::fs::read(&p).map_err(io_err(&p))?;
        Ok((p, bytes))
    }

    /// The colour image of a frame, decoded with the default [`Limits`].
    pub fn load_rgb(&self, rec: &ImageRecord) -> Result<image::RgbImage> {
        let (path, bytes) = self.read(&rec.file_name)?;
        let rgb =
            decode_image(&bytes, &Limits::default()).map_err(|source| DatasetError::Decode {
                path: path.clone(),
                source,
            })?;
        check_size(&path, rec, rgb.width(), rgb.height())?;
        Ok(rgb)
    }

    /// The depth map of a frame in metres, if it has one.
    pub fn load_depth(&self, rec: &ImageRecord) -> Result<Option<Depth>> {
        let Some(df) = &rec.depth_file else {
            return Ok(None);
        };
        let (path, bytes) = self.read(df)?;
        let spec = DepthSpec {
            depth_scale: rec.depth_scale,
            baseline_m: rec.baseline_m,
            fx: rec.intrinsics.map(|k| k.fx),
        };
        let d = decode_depth(&bytes, &spec, &Limits::default()).map_err(|source| {
            DatasetError::Decode {
                path: path.clone(),
                source,
            }
        })?;
        check_size(&path, rec, d.width as u32, d.height as u32)?;
        Ok(Some(d))
    }

    /// The frame (grey image, depth, camera) the detector sees.
    pub fn load_frame(&self, rec: &ImageRecord) -> Result<Frame> {
        let rgb = self.load_rgb(rec)?;
        let depth = self.load_depth(rec)?;
        let camera = rec.camera()?;
        Frame::new(Gray::from_rgb(&rgb), depth, camera)
            .map(|f| f.with_color(rgb))
            .map_err(|source| DatasetError::Frame {
                image_id: rec.id,
                source,
            })
    }

    /// The 8-bit instance mask of a frame, if it has one. An annotation's pixels are those equal
    /// to its `mask_value`.
    pub fn load_mask(&self, rec: &ImageRecord) -> Result<Option<image::GrayImage>> {
        let Some(mf) = &rec.mask_file else {
            return Ok(None);
        };
        let (path, bytes) = self.read(mf)?;
        let mut reader = image::ImageReader::new(std::io::Cursor::new(&bytes))
            .with_guessed_format()
            .map_err(io_err(&path))?;
        let lim = Limits::default();
        let mut il = image::Limits::default();
        let side = (lim.max_pixels as f64).sqrt() as u32 * 4;
        il.max_image_width = Some(side);
        il.max_image_height = Some(side);
        il.max_alloc = Some(lim.max_pixels * 2);
        reader.limits(il);
        let img = reader.decode().map_err(|e| DatasetError::Mask {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let mask = match img {
            image::DynamicImage::ImageLuma8(m) => m,
            other => {
                return Err(DatasetError::Mask {
                    path,
                    message: format!("must be 8-bit grey, got {:?}", other.color()),
                })
            }
        };
        check_size(&path, rec, mask.width(), mask.height())?;
        Ok(Some(mask))
    }

    /// A deterministic frame-level `k`-fold split: every image id lands in exactly one fold,
    /// fold sizes differ by at most one, and the assignment depends only on `(ids, k, seed)`.
    /// Each fold's ids are sorted.
    ///
    /// # Panics
    /// If `k == 0`.
    pub fn folds(&self, k: usize, seed: u64) -> Vec<Vec<u64>> {
        assert!(k > 0, "folds: k must be > 0");
        let mut ids: Vec<(u64, u64)> = self
            .images
            .iter()
            .map(|im| (splitmix64(seed ^ splitmix64(im.id)), im.id))
            .collect();
        ids.sort_unstable();
        let mut out = vec![Vec::new(); k];
        for (i, (_, id)) in ids.into_iter().enumerate() {
            out[i % k].push(id);
        }
        for f in &mut out {
            f.sort_unstable();
        }
        out
    }

    /// `annotations.json` as pretty JSON text.
    pub fn to_json(&self) -> String {
        let coco = CocoFile {
            info: self.info.clone(),
            categories: self.categories.clone(),
            images: self.images.clone(),
            annotations: self.annotations.clone(),
            extra: Default::default(),
        };
        serde_json::to_string_pretty(&coco).expect("serialising plain data cannot fail")
    }

    /// Write `annotations.json` into [`Dataset::root`] (pixels are not touched).
    pub fn write_annotations(&self) -> Result<()> {
        std::fs::create_dir_all(&self.root).map_err(io_err(&self.root))?;
        let p = self.root.join(ANNOTATIONS_FILE);
        std::fs::write(&p, self.to_json() + "\n").map_err(io_err(&p))
    }
}

fn with_path(e: DatasetError, p: &Path) -> DatasetError {
    use DatasetError::*;
    let p = p.to_path_buf();
    match e {
        UnknownImage {
            annotation_id,
            image_id,
            ..
        } => UnknownImage {
            path: p,
            annotation_id,
            image_id,
        },
        UnknownCategory {
            annotation_id,
            category_id,
            ..
        } => UnknownCategory {
            path: p,
            annotation_id,
            category_id,
        },
        BadBBox {
            annotation_id,
            bbox,
            ..
        } => BadBBox {
            path: p,
            annotation_id,
            bbox,
        },
        DuplicateId { list, id, .. } => DuplicateId { path: p, list, id },
        BadFileName {
            image_id,
            field,
            value,
            ..
        } => BadFileName {
            path: p,
            image_id,
            field,
            value,
        },
        BadImageRecord {
            image_id,
            field,
            value,
            why,
            ..
        } => BadImageRecord {
            path: p,
            image_id,
            field,
            value,
            why,
        },
        e => e,
    }
}

fn check_size(path: &Path, rec: &ImageRecord, w: u32, h: u32) -> Result<()> {
    if w != rec.width || h != rec.height {
        return Err(DatasetError::SizeMismatch {
            path: path.to_path_buf(),
            image_id: rec.id,
            got_w: w,
            got_h: h,
            want_w: rec.width,
            want_h: rec.height,
        });
    }
    Ok(())
}

/// SplitMix64 finaliser: a fixed, well-mixed hash so fold assignment never changes with a
/// library version.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A box to write with a frame.
#[derive(Clone, Debug, PartialEq)]
pub struct NewAnnotation {
    /// Its class (must be one of the writer's categories).
    pub category_id: u32,
    /// The box, pixels (written as COCO `xywh`).
    pub bbox: BBox,
    /// Doubtful box.
    pub suspect: bool,
    /// The object's value in the frame's mask.
    pub mask_value: Option<u32>,
    /// Visible pieces.
    pub n_parts: Option<u32>,
    /// Area in square pixels; `None` = mask pixel count if there is a mask and `mask_value`,
    /// else the box area.
    pub area: Option<f32>,
    /// Extra fields for the annotation record.
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// One frame to write.
#[derive(Clone, Debug)]
pub struct NewFrame<'a> {
    /// File stem: files become `rgb/<name>.png`, `depth/<name>.png`, `mask/<name>.png`.
    pub name: &'a str,
    /// Colour image.
    pub rgb: &'a image::RgbImage,
    /// Depth in metres (0 = missing), same size as `rgb`.
    pub depth: Option<&'a Depth>,
    /// Metres per 16-bit depth unit (0.001 = millimetres).
    pub depth_scale: f32,
    /// Intrinsics to record; `None` leaves them out (readers use the Kinect default).
    pub camera: Option<Camera>,
    /// 8-bit instance mask, same size as `rgb`.
    pub mask: Option<&'a image::GrayImage>,
    /// Boxes.
    pub annotations: Vec<NewAnnotation>,
    /// Extra fields for the image record.
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// Writes a dataset folder frame by frame; [`DatasetWriter::finish`] writes `annotations.json`.
/// Image ids and annotation ids count from 1 in the order written. Output is byte-for-byte
/// deterministic for the same inputs.
#[derive(Debug)]
pub struct DatasetWriter {
    root: PathBuf,
    info: serde_json::Value,
    categories: Vec<Category>,
    images: Vec<ImageRecord>,
    annotations: Vec<Annotation>,
    names: BTreeSet<String>,
}

fn write_png<P, C>(path: &Path, img: &image::ImageBuffer<P, C>) -> Result<()>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    img.save_with_format(path, image::ImageFormat::Png)
        .map_err(|source| match source {
            image::ImageError::IoError(e) => DatasetError::Io {
                path: path.to_path_buf(),
                source: e,
            },
            source => DatasetError::Encode {
                path: path.to_path_buf(),
                source,
            },
        })
}

impl DatasetWriter {
    /// Start a dataset in `root` (created if absent) with these classes.
    pub fn create(
        root: impl AsRef<Path>,
        info: serde_json::Value,
        categories: Vec<Category>,
    ) -> Result<DatasetWriter> {
        let root = root.as_ref().to_path_buf();
        for sub in ["rgb", "depth", "mask"] {
            let d = root.join(sub);
            std::fs::create_dir_all(&d).map_err(io_err(&d))?;
        }
        Ok(DatasetWriter {
            root,
            info,
            categories,
            images: Vec::new(),
            annotations: Vec::new(),
            names: BTreeSet::new(),
        })
    }

    /// Write one frame's PNGs and record its boxes. Returns the new image id.
    pub fn add_frame(&mut self, f: NewFrame<'_>) -> Result<u64> {
        let name = f.name.to_string();
        let ok = !name.is_empty()
            && !name.starts_with('.')
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c));
        if !ok {
            return Err(DatasetError::BadFrameName { name });
        }
        if self.names.contains(&name) {
            return Err(DatasetError::DuplicateFrameName { name });
        }
        let bad = |message: String| DatasetError::BadFrame {
            name: name.clone(),
            message,
        };
        let (w, h) = f.rgb.dimensions();
        if w == 0 || h == 0 {
            return Err(bad("image is empty".into()));
        }
        if !(f.depth_scale.is_finite() && f.depth_scale > 0.0) {
            return Err(bad(format!(
                "depth_scale = {} must be a finite number > 0",
                f.depth_scale
            )));
        }
        if let Some(d) = f.depth {
            if (d.width, d.height) != (w as usize, h as usize) {
                return Err(bad(format!(
                    "depth is {}x{} but image is {w}x{h}",
                    d.width, d.height
                )));
            }
        }
        if let Some(m) = f.mask {
            if m.dimensions() != (w, h) {
                return Err(bad(format!(
                    "mask is {}x{} but image is {w}x{h}",
                    m.width(),
                    m.height()
                )));
            }
        }
        for a in &f.annotations {
            if !self.categories.iter().any(|c| c.id == a.category_id) {
                return Err(bad(format!(
                    "category_id {} is not a category",
                    a.category_id
                )));
            }
            let b = a.bbox;
            if [b.x0, b.y0, b.x1, b.y1]
                .iter()
                .any(|v| !(v.is_finite() && *v >= 0.0))
                || b.x1 < b.x0
                || b.y1 < b.y0
            {
                return Err(bad(format!("bad bbox {b:?}")));
            }
        }
        // Encode depth first so an out-of-range value writes nothing.
        let depth16 = match f.depth {
            None => None,
            Some(d) => {
                let mut buf = Vec::with_capacity(d.data.len());
                for &z in &d.data {
                    if !Depth::is_valid(z) {
                        buf.push(0u16);
                        continue;
                    }
                    let u = (z / f.depth_scale).round();
                    if u.is_nan() || u > 65535.0 {
                        return Err(DatasetError::DepthOutOfRange {
                            name,
                            metres: z,
                            depth_scale: f.depth_scale,
                        });
                    }
                    buf.push((u as u16).max(1));
                }
                Some(
                    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, buf)
                        .expect("size checked"),
                )
            }
        };

        let id = self.images.len() as u64 + 1;
        let file_name = format!("rgb/{name}.png");
        write_png(&self.root.join(&file_name), f.rgb)?;
        let depth_file = match &depth16 {
            Some(img) => {
                let rel = format!("depth/{name}.png");
                write_png(&self.root.join(&rel), img)?;
                Some(rel)
            }
            None => None,
        };
        let mask_file = match f.mask {
            Some(m) => {
                let rel = format!("mask/{name}.png");
                write_png(&self.root.join(&rel), m)?;
                Some(rel)
            }
            None => None,
        };
        for a in f.annotations {
            let area = a.area.unwrap_or_else(|| match (f.mask, a.mask_value) {
                (Some(m), Some(v)) => m.pixels().filter(|p| p[0] as u32 == v).count() as f32,
                _ => a.bbox.area(),
            });
            self.annotations.push(Annotation {
                id: self.annotations.len() as u64 + 1,
                image_id: id,
                category_id: a.category_id,
                bbox: [a.bbox.x0, a.bbox.y0, a.bbox.width(), a.bbox.height()],
                area,
                iscrowd: 0,
                suspect: a.suspect,
                mask_value: a.mask_value,
                n_parts: a.n_parts,
                extra: a.extra,
            });
        }
        self.images.push(ImageRecord {
            id,
            file_name,
            depth_file,
            depth_scale: f.depth.map(|_| f.depth_scale),
            width: w,
            height: h,
            intrinsics: f.camera.map(Intrinsics::from),
            mask_file,
            baseline_m: None,
            extra: f.extra,
        });
        self.names.insert(name);
        Ok(id)
    }

    /// Write `annotations.json` and return the dataset as written.
    pub fn finish(self) -> Result<Dataset> {
        let ds = Dataset::from_parts(
            self.root,
            self.info,
            self.categories,
            self.images,
            self.annotations,
        )?;
        ds.write_annotations()?;
        Ok(ds)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny(dir: &Path) -> Dataset {
        let cats = vec![Category::new(1, "box"), Category::new(4, "mug")];
        let mut w =
            DatasetWriter::create(dir, serde_json::json!({"description": "t"}), cats).unwrap();
        for i in 0..3u32 {
            let rgb =
                image::RgbImage::from_fn(8, 6, |x, y| image::Rgb([x as u8 * 10, y as u8, i as u8]));
            let depth = Depth::from_metres(
                8,
                6,
                (0..48)
                    .map(|k| {
                        if k % 7 == 0 {
                            0.0
                        } else {
                            0.5 + k as f32 * 0.01
                        }
                    })
                    .collect(),
            );
            let mut mask = image::GrayImage::new(8, 6);
            for y in 1..4 {
                for x in 2..5 {
                    mask.put_pixel(x, y, image::Luma([2]));
                }
            }
            w.add_frame(NewFrame {
                name: &format!("f{i}"),
                rgb: &rgb,
                depth: Some(&depth),
                depth_scale: 0.001,
                camera: Some(Camera::new(5.0, 5.0, 3.5, 2.5).unwrap()),
                mask: Some(&mask),
                annotations: vec![
                    NewAnnotation {
                        category_id: 4,
                        bbox: BBox::new(2.0, 1.0, 5.0, 4.0),
                        suspect: false,
                        mask_value: Some(2),
                        n_parts: Some(1),
                        area: None,
                        extra: Default::default(),
                    },
                    NewAnnotation {
                        category_id: 1,
                        bbox: BBox::new(0.0, 0.0, 2.0, 2.0),
                        suspect: i == 1,
                        mask_value: None,
                        n_parts: None,
                        area: None,
                        extra: Default::default(),
                    },
                ],
                extra: Default::default(),
            })
            .unwrap();
        }
        w.finish().unwrap()
    }

    #[test]
    fn writer_then_reader_round_trip() {
        let tmp = tempfile::tempdir().unwrap();
        let written = tiny(tmp.path());
        let ds = Dataset::load(tmp.path()).unwrap();
        assert_eq!(ds.images, written.images);
        assert_eq!(ds.annotations, written.annotations);
        assert_eq!(ds.images.len(), 3);
        assert_eq!(ds.annotations_of(2).len(), 2);
        assert_eq!(ds.class_name(4), Some("mug"));
        assert_eq!(ds.category_id("box"), Some(1));
        assert_eq!(ds.category_id("nope"), None);
        let g = ds.gt_boxes(2, "box");
        assert_eq!(g, vec![(BBox::new(0.0, 0.0, 2.0, 2.0), true)]);
        assert!(!ds.gt_boxes(1, "box")[0].1);
        // area from the mask: 3x3 pixels.
        assert_eq!(ds.annotations_of(1)[0].area, 9.0);
        assert_eq!(ds.images[0].name(), "f0");
        // mask and 16-bit depth on disk, read with the image crate directly.
        let mask = ds.load_mask(&ds.images[0]).unwrap().unwrap();
        assert_eq!(mask.get_pixel(3, 2)[0], 2);
        assert_eq!(mask.get_pixel(0, 0)[0], 0);
        let d = image::open(tmp.path().join("depth/f0.png")).unwrap();
        let d = d.as_luma16().expect("16-bit depth");
        assert_eq!(d.get_pixel(1, 0)[0], 510);
        assert_eq!(d.get_pixel(0, 0)[0], 0);
    }

    #[test]
    fn frames_load_through_the_decoders() {
        let tmp = tempfile::tempdir().unwrap();
        let ds = tiny(tmp.path());
        let fr = ds.load_frame(&ds.images[0]);
        let fr = fr.unwrap();
        assert_eq!((fr.gray.width, fr.gray.height), (8, 6));
        let d = fr.depth.unwrap();
        assert!((d.at(1, 0) - 0.51).abs() < 1e-4);
        assert_eq!(d.at(0, 0), 0.0);
        assert_eq!(fr.camera.fx, 5.0);
        let rgb = ds.load_rgb(&ds.images[2]).unwrap();
        assert_eq!(rgb.get_pixel(3, 1).0, [30, 1, 2]);
    }

    fn write_json(dir: &Path, v: &serde_json::Value) {
        std::fs::write(dir.join(ANNOTATIONS_FILE), v.to_string()).unwrap();
    }

    fn base() -> serde_json::Value {
        serde_json::json!({
            "info": {}, "categories": [{"id": 1, "name": "box", "supercategory": "x"}],
            "images": [{"id": 7, "file_name": "rgb/a.png", "width": 4, "height": 4, "subset": "s"}],
            "annotations": [{"id": 1, "image_id": 7, "category_id": 1, "bbox": [0, 0, 2, 2],
                             "area": 4, "iscrowd": 0, "source_object_id": 3}]
        })
    }

    #[test]
    fn load_errors_name_file_and_field() {
        let tmp = tempfile::tempdir().unwrap();
        let e = Dataset::load(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("annotations.json"), "{e}");

        std::fs::write(tmp.path().join(ANNOTATIONS_FILE), "{ not json").unwrap();
        let e = Dataset::load(tmp.path()).unwrap_err().to_string();
        assert!(
            e.contains("annotations.json") && e.contains("bad JSON"),
            "{e}"
        );

        let mut v = base();
        v["annotations"][0]["image_id"] = 8.into();
        write_json(tmp.path(), &v);
        let e = Dataset::load(tmp.path()).unwrap_err().to_string();
        assert!(
            e.contains("image_id = 8") && e.contains("annotations.json"),
            "{e}"
        );

        let mut v = base();
        v["annotations"][0]["category_id"] = 9.into();
        write_json(tmp.path(), &v);
        let e = Dataset::load(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("category_id = 9"), "{e}");

        let mut v = base();
        v["annotations"][0]["bbox"] = serde_json::json!([0, -1, 2, 2]);
        write_json(tmp.path(), &v);
        let e = Dataset::load(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("bbox"), "{e}");

        let mut v = base();
        v["annotations"][0]["bbox"] = serde_json::json!([0, 1e60, 2, 2]);
        write_json(tmp.path(), &v);
        assert!(matches!(
            Dataset::load(tmp.path()),
            Err(DatasetError::BadBBox { .. })
        ));

        let mut v = base();
        v["images"][0]["file_name"] = "../../etc/passwd".into();
        write_json(tmp.path(), &v);
        let e = Dataset::load(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("file_name"), "{e}");

        let mut v = base();
        v["images"][0].as_object_mut().unwrap().remove("width");
        write_json(tmp.path(), &v);
        let e = Dataset::load(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("width"), "{e}");

        // Unknown fields are tolerated and kept.
        write_json(tmp.path(), &base());
        let ds = Dataset::load(tmp.path()).unwrap();
        assert_eq!(ds.images[0].extra["subset"], "s");
        assert!(ds.to_json().contains("source_object_id"));
        // A missing frame file is an I/O error naming it.
        let e = ds.load_rgb(&ds.images[0]).unwrap_err().to_string();
        assert!(e.contains("a.png"), "{e}");
    }

    #[test]
    fn folds_partition_deterministically() {
        let images: Vec<ImageRecord> = (1..=23)
            .map(|id| ImageRecord {
                id,
                file_name: format!("rgb/{id}.png"),
                width: 1,
                height: 1,
                ..Default::default()
            })
            .collect();
        let ds = Dataset::from_parts(PathBuf::new(), Default::default(), vec![], images, vec![])
            .unwrap();
        let f = ds.folds(5, 42);
        assert_eq!(f, ds.folds(5, 42));
        assert_ne!(f, ds.folds(5, 43));
        let mut all: Vec<u64> = f.iter().flatten().copied().collect();
        all.sort_unstable();
        assert_eq!(all, (1..=23).collect::<Vec<_>>());
        let sizes: Vec<usize> = f.iter().map(|x| x.len()).collect();
        assert!(sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1);
    }

    fn mosd_dir() -> Option<PathBuf> {
        [
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../shared/data/mosd-learn"
            )),
            PathBuf::from("/work/shared/data/mosd-learn"),
        ]
        .into_iter()
        .find(|p| p.join(ANNOTATIONS_FILE).is_file())
    }

    #[test]
    fn reads_mosd_learn_when_present() {
        let Some(dir) = mosd_dir() else {
            println!("SKIP: mosd-learn not found beside the repository");
            return;
        };
        let ds = Dataset::load(&dir).unwrap();
        assert_eq!(ds.images.len(), 45);
        assert_eq!(ds.annotations.len(), 112);
        assert_eq!(ds.class_counts()["box"], 71);
        assert_eq!(ds.category_id("tin"), Some(6));
        let rec = &ds.images[0];
        let mask = ds.load_mask(rec).unwrap().unwrap();
        // Every box is the tight box of its mask value.
        for a in ds.annotations_of(rec.id) {
            let v = a.mask_value.unwrap() as u8;
            let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
            for (x, y, p) in mask.enumerate_pixels() {
                if p[0] == v {
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x);
                    y1 = y1.max(y);
                }
            }
            let b = a.bbox;
            assert!((b[0] - x0 as f32).abs() <= 1.0 && (b[1] - y0 as f32).abs() <= 1.0);
            assert!((b[0] + b[2] - x1 as f32).abs() <= 1.5, "{b:?} {x1}");
            assert!((b[1] + b[3] - y1 as f32).abs() <= 1.5, "{b:?} {y1}");
        }
        let folds = ds.folds(5, 0);
        assert_eq!(folds.iter().map(|f| f.len()).sum::<usize>(), 45);
        // Frames load through the decoders; objects sit 0.5-1.2 m away.
        let fr = ds.load_frame(rec).unwrap();
        assert_eq!((fr.gray.width, fr.gray.height), (640, 480));
        assert_eq!(fr.camera.fx, 525.0);
        let d = fr.depth.unwrap();
        for a in ds.annotations_of(rec.id) {
            let v = a.mask_value.unwrap() as u8;
            let mut zs: Vec<f32> = mask
                .enumerate_pixels()
                .filter(|p| p.2[0] == v)
                .map(|p| d.at(p.0 as usize, p.1 as usize))
                .filter(|z| *z > 0.0)
                .collect();
            zs.sort_by(f32::total_cmp);
            let med = zs[zs.len() / 2];
            assert!((0.4..1.3).contains(&med), "median object depth {med}");
        }
    }
}
