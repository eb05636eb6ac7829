//! `visualization_msgs`: [`Marker`] and [`MarkerArray`], the 3-D scene of `dynav/agent/{id}/scene`
//! (ROS 2 Humble's definitions, which Foxglove's and RViz's 3-D views draw), with builders for the
//! shapes dynav draws.

use super::builtin_interfaces::Duration;
use super::geometry_msgs::{Point, Pose, Quaternion, Vector3};
use super::sensor_msgs::CompressedImage;
use super::std_msgs::{ColorRGBA, Header};
use serde::{Deserialize, Serialize};

/// `visualization_msgs/msg/UVCoordinate`: texture coordinates of a marker point.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UVCoordinate {
    /// u.
    pub u: f32,
    /// v.
    pub v: f32,
}

/// `visualization_msgs/msg/MeshFile`: a mesh carried inside the message.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct MeshFile {
    /// File name (its extension names the format).
    pub filename: String,
    /// The file's bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/Marker`: one shape of a scene.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// Stamp and the frame the pose is in.
    pub header: Header,
    /// Namespace: with `id`, the identity of the shape across messages.
    pub ns: String,
    /// Identity within the namespace.
    pub id: i32,
    /// Shape: [`Marker::SPHERE`], [`Marker::CYLINDER`], ...
    #[serde(rename = "type")]
    pub kind: i32,
    /// [`Marker::ADD`] (add or replace), [`Marker::DELETE`], [`Marker::DELETEALL`].
    pub action: i32,
    /// Pose of the shape's centre.
    pub pose: Pose,
    /// Size: diameters for spheres and cylinders (x, y) and height (z), edge lengths for cubes,
    /// line width (x) for lines, text height (z) for text.
    pub scale: Vector3,
    /// Colour.
    pub color: ColorRGBA,
    /// How long the shape stays without an update (0: until replaced or deleted).
    pub lifetime: Duration,
    /// Whether the shape follows its frame as that frame moves.
    pub frame_locked: bool,
    /// Vertices of lines, lists and triangles.
    pub points: Vec<Point>,
    /// Per-point colours (empty: all `color`).
    pub colors: Vec<ColorRGBA>,
    /// Texture of a triangle list (unused by dynav).
    pub texture_resource: String,
    /// Embedded texture (unused by dynav).
    pub texture: CompressedImage,
    /// Texture coordinates (unused by dynav).
    pub uv_coordinates: Vec<UVCoordinate>,
    /// Text of a [`Marker::TEXT_VIEW_FACING`] marker.
    pub text: String,
    /// Mesh URI of a [`Marker::MESH_RESOURCE`] marker (unused by dynav).
    pub mesh_resource: String,
    /// Embedded mesh (unused by dynav).
    pub mesh_file: MeshFile,
    /// Whether a mesh uses its own materials.
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    /// An arrow (`points[0]` to `points[1]`, or along the pose's x).
    pub const ARROW: i32 = 0;
    /// A box.
    pub const CUBE: i32 = 1;
    /// A sphere (ellipsoid).
    pub const SPHERE: i32 = 2;
    /// An upright cylinder (along the pose's z).
    pub const CYLINDER: i32 = 3;
    /// A polyline through `points`.
    pub const LINE_STRIP: i32 = 4;
    /// Line segments, pairs of `points`.
    pub const LINE_LIST: i32 = 5;
    /// Many cubes.
    pub const CUBE_LIST: i32 = 6;
    /// Many spheres.
    pub const SPHERE_LIST: i32 = 7;
    /// Points.
    pub const POINTS: i32 = 8;
    /// Text that always faces the viewer.
    pub const TEXT_VIEW_FACING: i32 = 9;
    /// A mesh.
    pub const MESH_RESOURCE: i32 = 10;
    /// Triangles, triples of `points`.
    pub const TRIANGLE_LIST: i32 = 11;
    /// Add or replace the shape.
    pub const ADD: i32 = 0;
    /// Same as [`Marker::ADD`].
    pub const MODIFY: i32 = 0;
    /// Delete the shape `ns`/`id`.
    pub const DELETE: i32 = 2;
    /// Delete every shape (of every namespace) shown so far.
    pub const DELETEALL: i32 = 3;

    /// A shape added in `header`'s frame: `kind` at `position` (upright), of `scale`, `color`.
    pub fn shape(
        header: &Header,
        ns: &str,
        id: i32,
        kind: i32,
        position: Point,
        scale: Vector3,
        color: ColorRGBA,
    ) -> Self {
        Marker {
            header: header.clone(),
            ns: ns.to_owned(),
            id,
            kind,
            action: Self::ADD,
            pose: Pose { position, orientation: Quaternion::IDENTITY },
            scale,
            color,
            ..Marker::default()
        }
    }

    /// A marker that clears everything shown so far: the first marker of a scene that replaces
    /// the previous one whole (so a vanished obstacle does not linger).
    pub fn delete_all(header: &Header) -> Self {
        Marker { header: header.clone(), action: Self::DELETEALL, ..Marker::default() }
    }
}

/// `visualization_msgs/msg/MarkerArray`: a whole scene.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    /// The shapes, applied in order.
    pub markers: Vec<Marker>,
}
