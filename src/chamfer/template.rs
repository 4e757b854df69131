//! Silhouette templates: exterior contour edgels of a prototype, with orientations.

/// One template edgel, in template units: `u`, `v` are offsets from the template box's
/// top-left corner divided by the box *height* (so `v ∈ [0, 1]`, `u ∈ [0, aspect]`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Edgel {
    /// Horizontal offset / box height.
    pub u: f32,
    /// Vertical offset / box height.
    pub v: f32,
    /// Orientation of the contour's gradient modulo π, radians in `[0, π)`.
    pub theta: f32,
}

/// A silhouette template of one view.
#[derive(Clone, Debug, PartialEq)]
pub struct Template {
    /// Identifier, unique within its model (`view3`, `view3_mirror`).
    pub id: String,
    /// Box width / height.
    pub aspect: f32,
    /// Height of the prototype box in pixels: the model scale s_m.
    pub model_height_px: f32,
    /// Exterior contour edgels.
    pub edgels: Vec<Edgel>,
    /// Whether this is the mirrored copy of another template.
    pub mirrored: bool,
}

impl Template {
    /// The left-right mirror: u → aspect − u, θ → π − θ (mod π).
    pub fn mirror(&self) -> Template {
        let pi = std::f32::consts::PI;
        Template {
            id: format!("{}_mirror", self.id),
            aspect: self.aspect,
            model_height_px: self.model_height_px,
            edgels: self
                .edgels
                .iter()
                .map(|e| {
                    let t = pi - e.theta;
                    Edgel {
                        u: self.aspect - e.u,
                        v: e.v,
                        theta: if t >= pi { t - pi } else { t },
                    }
                })
                .collect(),
            mirrored: !self.mirrored,
        }
    }
}
