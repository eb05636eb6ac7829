//! `sensor_msgs`: [`PointField`], [`PointCloud2`] and [`Image`], with builders and readers.
//!
//! The readers take clouds and images from anywhere (a Livox driver, Fast-LIO, another
//! language) and so validate everything: a malformed message gives a [`ProtoError`], never a
//! panic or an out-of-bounds read.

use super::std_msgs::Header;
use crate::ProtoError;
use serde::{Deserialize, Serialize};

/// `sensor_msgs/msg/PointField`: one named field of a [`PointCloud2`] point.
#[derive(Debug, Clone, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct PointField {
    /// Field name, e.g. `"x"`, `"intensity"`.
    pub name: String,
    /// Byte offset of the field from the start of the point.
    pub offset: u32,
    /// Datatype code: one of the associated constants ([`PointField::FLOAT32`], ...).
    pub datatype: u8,
    /// Number of elements of the datatype in the field (1 for scalars).
    pub count: u32,
}

impl PointField {
    /// `int8`.
    pub const INT8: u8 = 1;
    /// `uint8`.
    pub const UINT8: u8 = 2;
    /// `int16`.
    pub const INT16: u8 = 3;
    /// `uint16`.
    pub const UINT16: u8 = 4;
    /// `int32`.
    pub const INT32: u8 = 5;
    /// `uint32`.
    pub const UINT32: u8 = 6;
    /// `float32`.
    pub const FLOAT32: u8 = 7;
    /// `float64`.
    pub const FLOAT64: u8 = 8;

    /// A field description.
    pub fn new(name: impl Into<String>, offset: u32, datatype: u8, count: u32) -> Self {
        PointField { name: name.into(), offset, datatype, count }
    }

    /// Size in bytes of one element of a datatype code, `None` for unknown codes.
    pub fn datatype_size(datatype: u8) -> Option<usize> {
        match datatype {
            Self::INT8 | Self::UINT8 => Some(1),
            Self::INT16 | Self::UINT16 => Some(2),
            Self::INT32 | Self::UINT32 | Self::FLOAT32 => Some(4),
            Self::FLOAT64 => Some(8),
            _ => None,
        }
    }

    /// Name of a datatype code (`"FLOAT32"`, ...), `"unknown"` for unknown codes.
    pub fn datatype_name(datatype: u8) -> &'static str {
        match datatype {
            Self::INT8 => "INT8",
            Self::UINT8 => "UINT8",
            Self::INT16 => "INT16",
            Self::UINT16 => "UINT16",
            Self::INT32 => "INT32",
            Self::UINT32 => "UINT32",
            Self::FLOAT32 => "FLOAT32",
            Self::FLOAT64 => "FLOAT64",
            _ => "unknown",
        }
    }
}

/// `sensor_msgs/msg/PointCloud2`: a cloud of points with an arbitrary, self-described layout.
///
/// On `dynav/agent/{id}/points` a lidar sub-scan in the body frame B. Build one with
/// [`PointCloud2::from_xyz`] / [`PointCloud2::from_xyzi`]; read any layout with float `x`, `y`,
/// `z` fields (e.g. the Livox driver's `xfer_format` 0) with [`PointCloud2::read_xyz`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PointCloud2 {
    /// Stamp and frame.
    pub header: Header,
    /// Number of rows (1 for an unordered cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// Layout of one point.
    pub fields: Vec<PointField>,
    /// Byte order of the data.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row (at least `width * point_step`).
    pub row_step: u32,
    /// The points, `height` rows of `row_step` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
    /// True if no point is invalid (NaN or infinite).
    pub is_dense: bool,
}

/// Where and how to read one float field in each point.
#[derive(Debug, Clone, Copy)]
struct FloatField {
    offset: usize,
    wide: bool,
}

impl FloatField {
    #[inline]
    fn read(self, point: &[u8], big_endian: bool) -> Option<f32> {
        if self.wide {
            let bytes: [u8; 8] = point.get(self.offset..self.offset + 8)?.try_into().ok()?;
            let v = if big_endian { f64::from_be_bytes(bytes) } else { f64::from_le_bytes(bytes) };
            Some(v as f32)
        } else {
            let bytes: [u8; 4] = point.get(self.offset..self.offset + 4)?.try_into().ok()?;
            Some(if big_endian { f32::from_be_bytes(bytes) } else { f32::from_le_bytes(bytes) })
        }
    }
}

impl PointCloud2 {
    /// Bytes per point of the Livox driver's `xfer_format` 0 cloud.
    pub const LIVOX_POINT_STEP: u32 = 26;

    /// The fields of a Livox driver (livox_ros_driver2) `xfer_format` 0 cloud: x, y, z,
    /// intensity f32, tag u8, line u8, timestamp f64 (unaligned at offset 18).
    pub fn livox_fields() -> Vec<PointField> {
        vec![
            PointField::new("x", 0, PointField::FLOAT32, 1),
            PointField::new("y", 4, PointField::FLOAT32, 1),
            PointField::new("z", 8, PointField::FLOAT32, 1),
            PointField::new("intensity", 12, PointField::FLOAT32, 1),
            PointField::new("tag", 16, PointField::UINT8, 1),
            PointField::new("line", 17, PointField::UINT8, 1),
            PointField::new("timestamp", 18, PointField::FLOAT64, 1),
        ]
    }

    /// A Livox driver `xfer_format` 0 cloud (see [`PointCloud2::livox_fields`]) of `points`:
    /// intensity 100, tag 0x10 (single return), line = point index mod 4 (the Mid-360's four
    /// laser lines), timestamp = `t0_s` + index x `dt_s` (seconds, as the driver writes them).
    ///
    /// # Panics
    /// If there are more than `u32::MAX / 26` points.
    pub fn from_livox(header: Header, points: &[[f32; 3]], t0_s: f64, dt_s: f64) -> Self {
        let mut data = Vec::with_capacity(points.len() * Self::LIVOX_POINT_STEP as usize);
        for (i, p) in points.iter().enumerate() {
            for c in p {
                data.extend_from_slice(&c.to_le_bytes());
            }
            data.extend_from_slice(&100.0f32.to_le_bytes());
            data.push(0x10);
            data.push((i % 4) as u8);
            data.extend_from_slice(&(t0_s + i as f64 * dt_s).to_le_bytes());
        }
        Self::packed(header, points.len(), Self::livox_fields(), Self::LIVOX_POINT_STEP, data, points.iter().flatten())
    }

    /// An unordered cloud (height 1) of `x, y, z` FLOAT32 points: offsets 0, 4, 8,
    /// `point_step` 12, little-endian, `is_dense` true unless a coordinate is not finite.
    ///
    /// # Panics
    /// If there are more than `u32::MAX / 12` points (no CDR payload could carry them).
    pub fn from_xyz(header: Header, points: &[[f32; 3]]) -> Self {
        let mut data = Vec::with_capacity(points.len() * 12);
        for p in points {
            for c in p {
                data.extend_from_slice(&c.to_le_bytes());
            }
        }
        Self::packed(header, points.len(), Self::xyz_fields(), 12, data, points.iter().flatten())
    }

    /// As [`PointCloud2::from_xyz`] with a FLOAT32 `intensity` at offset 12, `point_step` 16;
    /// each point is `[x, y, z, intensity]`.
    ///
    /// # Panics
    /// If there are more than `u32::MAX / 16` points.
    pub fn from_xyzi(header: Header, points: &[[f32; 4]]) -> Self {
        let mut data = Vec::with_capacity(points.len() * 16);
        for p in points {
            for c in p {
                data.extend_from_slice(&c.to_le_bytes());
            }
        }
        let mut fields = Self::xyz_fields();
        fields.push(PointField::new("intensity", 12, PointField::FLOAT32, 1));
        Self::packed(header, points.len(), fields, 16, data, points.iter().flat_map(|p| &p[..3]))
    }

    fn xyz_fields() -> Vec<PointField> {
        vec![
            PointField::new("x", 0, PointField::FLOAT32, 1),
            PointField::new("y", 4, PointField::FLOAT32, 1),
            PointField::new("z", 8, PointField::FLOAT32, 1),
        ]
    }

    fn packed<'a>(
        header: Header,
        n: usize,
        fields: Vec<PointField>,
        point_step: u32,
        data: Vec<u8>,
        mut coords: impl Iterator<Item = &'a f32>,
    ) -> Self {
        let width = u32::try_from(n)
            .ok()
            .filter(|w| w.checked_mul(point_step).is_some())
            .unwrap_or_else(|| panic!("{n} points do not fit in a PointCloud2"));
        PointCloud2 {
            header,
            height: 1,
            width,
            fields,
            is_bigendian: false,
            point_step,
            row_step: width * point_step,
            data,
            is_dense: coords.all(|c| c.is_finite()),
        }
    }

    /// Number of points (`width * height`).
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// True if the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The field named `name`, if the cloud has one.
    pub fn field(&self, name: &str) -> Option<&PointField> {
        self.fields.iter().find(|f| f.name == name)
    }

    /// Reads the `x, y, z` coordinates of every point, row by row.
    ///
    /// Works for any layout whose `x`, `y`, `z` fields are FLOAT32 (FLOAT64 is read too, and
    /// narrowed): extra fields, padding, any `point_step`, `row_step` padding between rows,
    /// `height > 1` and big-endian data. Invalid points (NaN) are returned as they are;
    /// filter them if `is_dense` is false.
    ///
    /// # Errors
    /// [`ProtoError::MissingField`] or [`ProtoError::FieldDatatype`] for the fields,
    /// [`ProtoError::PointCloudLayout`] if steps, offsets and data length do not agree.
    pub fn read_xyz(&self) -> Result<Vec<[f32; 3]>, ProtoError> {
        self.read_float_fields(["x", "y", "z"])
    }

    /// Reads the named float fields (FLOAT32 or FLOAT64) of every point, row by row; see
    /// [`PointCloud2::read_xyz`]. E.g. `read_float_fields(["x", "y", "z", "intensity"])`.
    ///
    /// # Errors
    /// As [`PointCloud2::read_xyz`].
    pub fn read_float_fields<const N: usize>(&self, names: [&str; N]) -> Result<Vec<[f32; N]>, ProtoError> {
        let layout = |msg: String| ProtoError::PointCloudLayout(msg);
        let point_step = self.point_step as usize;
        let mut readers = [FloatField { offset: 0, wide: false }; N];
        for (reader, name) in readers.iter_mut().zip(names) {
            let field = self.field(name).ok_or_else(|| ProtoError::MissingField {
                name: name.to_owned(),
                present: self.fields.iter().map(|f| f.name.as_str()).collect::<Vec<_>>().join(", "),
            })?;
            let wide = match field.datatype {
                PointField::FLOAT32 => false,
                PointField::FLOAT64 => true,
                other => {
                    return Err(ProtoError::FieldDatatype {
                        name: name.to_owned(),
                        datatype: other,
                        datatype_name: PointField::datatype_name(other),
                    })
                }
            };
            let size = if wide { 8 } else { 4 };
            let offset = field.offset as usize;
            if offset + size > point_step {
                return Err(layout(format!(
                    "field {name:?} at offset {offset} ({size} bytes) does not fit in point_step {point_step}"
                )));
            }
            *reader = FloatField { offset, wide };
        }

        let (width, height) = (self.width as usize, self.height as usize);
        if width == 0 || height == 0 {
            return Ok(Vec::new());
        }
        if point_step == 0 {
            return Err(layout(format!("point_step is 0 for a cloud of {width} x {height} points")));
        }
        let row_bytes = width
            .checked_mul(point_step)
            .ok_or_else(|| layout(format!("width {width} x point_step {point_step} overflows")))?;
        // A single row needs no row_step; with several, rows start row_step bytes apart.
        let row_step = if height == 1 { row_bytes } else { self.row_step as usize };
        if row_step < row_bytes {
            return Err(layout(format!(
                "row_step {row_step} is smaller than width {width} x point_step {point_step} = {row_bytes}"
            )));
        }
        let needed = (height - 1)
            .checked_mul(row_step)
            .and_then(|b| b.checked_add(row_bytes))
            .ok_or_else(|| layout(format!("{height} rows of {row_step} bytes overflow")))?;
        if self.data.len() < needed {
            return Err(layout(format!(
                "data has {} bytes, {height} rows x {width} points (row_step {row_step}, point_step {point_step}) need {needed}",
                self.data.len()
            )));
        }

        let mut out = Vec::with_capacity(width * height);
        let short = || layout("point data out of bounds".to_owned());
        for row in 0..height {
            let start = row * row_step;
            let row_data = self.data.get(start..start + row_bytes).ok_or_else(short)?;
            for point in row_data.chunks_exact(point_step) {
                let mut values = [0.0f32; N];
                for (value, reader) in values.iter_mut().zip(&readers) {
                    *value = reader.read(point, self.is_bigendian).ok_or_else(short)?;
                }
                out.push(values);
            }
        }
        Ok(out)
    }
}

/// `sensor_msgs/msg/Image`: a 2-D image; on `dynav/agent/{id}/obs_map` the 36x36 obstacle map
/// as `32FC1` (rows = azimuth sectors, columns = age, newest first; DESIGN §4).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    /// Stamp and frame.
    pub header: Header,
    /// Number of rows.
    pub height: u32,
    /// Number of columns.
    pub width: u32,
    /// Pixel encoding, e.g. `"32FC1"`, `"mono8"`, `"rgb8"`.
    pub encoding: String,
    /// 1 if multi-byte pixel data is big-endian.
    pub is_bigendian: u8,
    /// Bytes per row (at least `width` x bytes per pixel).
    pub step: u32,
    /// The pixels, `height` rows of `step` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

impl Image {
    /// Encoding of a single-channel 32-bit float image.
    pub const ENCODING_32FC1: &'static str = "32FC1";

    /// A `32FC1` image of `rows x cols` pixels from row-major values (little-endian,
    /// `step = cols * 4`).
    ///
    /// # Errors
    /// [`ProtoError::Image`] if `values.len() != rows * cols` or the image is too large for a
    /// message.
    pub fn from_mono_f32(header: Header, rows: u32, cols: u32, values: &[f32]) -> Result<Self, ProtoError> {
        let step = cols
            .checked_mul(4)
            .filter(|s| s.checked_mul(rows).is_some())
            .ok_or_else(|| ProtoError::Image(format!("{rows}x{cols} 32FC1 image is too large")))?;
        let expected = rows as usize * cols as usize;
        if values.len() != expected {
            return Err(ProtoError::Image(format!(
                "{} values given for a {rows}x{cols} image, expected {expected}",
                values.len()
            )));
        }
        let mut data = Vec::with_capacity(expected * 4);
        for v in values {
            data.extend_from_slice(&v.to_le_bytes());
        }
        Ok(Image {
            header,
            height: rows,
            width: cols,
            encoding: Self::ENCODING_32FC1.to_owned(),
            is_bigendian: 0,
            step,
            data,
        })
    }

    /// Reads a `32FC1` image as row-major values (`height * width` of them), honouring
    /// `step` and `is_bigendian`.
    ///
    /// # Errors
    /// [`ProtoError::Image`] if the encoding is not `32FC1`, `step` is smaller than a row, or
    /// the data is too short.
    pub fn to_mono_f32(&self) -> Result<Vec<f32>, ProtoError> {
        if self.encoding != Self::ENCODING_32FC1 {
            return Err(ProtoError::Image(format!(
                "encoding is {:?}, expected {:?}",
                self.encoding,
                Self::ENCODING_32FC1
            )));
        }
        let (rows, cols) = (self.height as usize, self.width as usize);
        if rows == 0 || cols == 0 {
            return Ok(Vec::new());
        }
        let row_bytes = cols * 4;
        let step = self.step as usize;
        if step < row_bytes {
            return Err(ProtoError::Image(format!("step {step} is smaller than width {cols} x 4 bytes = {row_bytes}")));
        }
        let needed = (rows - 1)
            .checked_mul(step)
            .and_then(|b| b.checked_add(row_bytes))
            .ok_or_else(|| ProtoError::Image(format!("{rows} rows of {step} bytes overflow")))?;
        if self.data.len() < needed {
            return Err(ProtoError::Image(format!(
                "data has {} bytes, {rows} rows of step {step} need {needed}",
                self.data.len()
            )));
        }
        let big_endian = self.is_bigendian != 0;
        let mut out = Vec::with_capacity(rows * cols);
        for row in 0..rows {
            let start = row * step;
            let row_data = self
                .data
                .get(start..start + row_bytes)
                .ok_or_else(|| ProtoError::Image("pixel data out of bounds".to_owned()))?;
            out.extend(row_data.chunks_exact(4).map(|b| {
                let b = [b[0], b[1], b[2], b[3]];
                if big_endian {
                    f32::from_be_bytes(b)
                } else {
                    f32::from_le_bytes(b)
                }
            }));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A Livox `xfer_format` 0 point: x, y, z, intensity f32, tag u8, line u8, timestamp f64.
    fn livox_cloud(points: &[[f32; 3]], big_endian: bool) -> PointCloud2 {
        let fields = PointCloud2::livox_fields();
        let mut data = Vec::new();
        for (i, p) in points.iter().enumerate() {
            let f = |v: f32| {
                if big_endian {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            };
            for c in p {
                data.extend_from_slice(&f(*c));
            }
            data.extend_from_slice(&f(10.0 + i as f32));
            data.push(0x10);
            data.push((i % 4) as u8);
            let t = 1.7e9 + i as f64 * 1e-5;
            data.extend_from_slice(&if big_endian { t.to_be_bytes() } else { t.to_le_bytes() });
        }
        PointCloud2 {
            header: Header::new(5, "livox_frame"),
            height: 1,
            width: points.len() as u32,
            fields,
            is_bigendian: big_endian,
            point_step: PointCloud2::LIVOX_POINT_STEP,
            row_step: PointCloud2::LIVOX_POINT_STEP * points.len() as u32,
            data,
            is_dense: true,
        }
    }

    const PTS: [[f32; 3]; 3] = [[1.0, -2.0, 0.5], [3.25, 4.5, -0.125], [-7.0, 0.0, 9.75]];

    #[test]
    fn from_livox_is_the_drivers_layout() {
        let c = PointCloud2::from_livox(Header::new(1, "livox_frame"), &PTS, 100.0, 1e-5);
        let reference = livox_cloud(&PTS, false);
        assert_eq!((&c.fields, c.is_bigendian, c.is_dense), (&reference.fields, false, true));
        assert_eq!(c.data[..12], reference.data[..12], "x, y, z as the driver lays them out");
        assert_eq!((c.data[16], c.data[26 + 17]), (0x10, 1), "tag, and the line of point 1");
        assert_eq!(c.read_xyz().expect("read"), PTS);
        assert_eq!((c.point_step, c.row_step, c.width), (26, 78, 3));
        let ts = f64::from_le_bytes(c.data[26 + 18..26 + 26].try_into().expect("8 bytes"));
        assert!((ts - 100.00001).abs() < 1e-9);
    }

    #[test]
    fn from_xyz_layout_and_read_back() {
        let cloud = PointCloud2::from_xyz(Header::new(1, "b"), &PTS);
        assert_eq!((cloud.height, cloud.width, cloud.point_step, cloud.row_step), (1, 3, 12, 36));
        assert_eq!(cloud.data.len(), 36);
        assert!(cloud.is_dense && !cloud.is_bigendian);
        assert_eq!(cloud.fields[2], PointField::new("z", 8, PointField::FLOAT32, 1));
        assert_eq!(cloud.read_xyz().expect("read"), PTS);

        let xyzi = PointCloud2::from_xyzi(Header::default(), &[[1.0, 2.0, 3.0, 0.5]]);
        assert_eq!((xyzi.point_step, xyzi.row_step), (16, 16));
        assert_eq!(xyzi.field("intensity").map(|f| f.offset), Some(12));
        assert_eq!(xyzi.read_float_fields(["x", "y", "z", "intensity"]).expect("read"), [[1.0, 2.0, 3.0, 0.5]]);

        let nan = PointCloud2::from_xyz(Header::default(), &[[f32::NAN, 0.0, 0.0]]);
        assert!(!nan.is_dense);
        assert!(PointCloud2::from_xyz(Header::default(), &[]).read_xyz().expect("empty").is_empty());
    }

    #[test]
    fn reads_livox_26_byte_points() {
        let cloud = livox_cloud(&PTS, false);
        assert_eq!(cloud.read_xyz().expect("livox"), PTS);
        let ts = cloud.read_float_fields(["timestamp"]).expect("f64 field");
        assert_eq!(ts[1][0], (1.7e9 + 1e-5) as f32);
    }

    #[test]
    fn reads_big_endian_clouds() {
        let cloud = livox_cloud(&PTS, true);
        assert_eq!(cloud.read_xyz().expect("big-endian"), PTS);
        let mut wrong = cloud.clone();
        wrong.is_bigendian = false;
        assert_ne!(wrong.read_xyz().expect("still readable"), PTS);
    }

    #[test]
    fn honours_row_step_and_height() {
        // 2 rows x 2 points of 12 bytes, rows padded to 28 bytes.
        let pts = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0], [10.0, 11.0, 12.0]];
        let packed = PointCloud2::from_xyz(Header::default(), &pts);
        let mut data = packed.data[..24].to_vec();
        data.extend_from_slice(&[0xEE; 4]);
        data.extend_from_slice(&packed.data[24..48]);
        let cloud = PointCloud2 { height: 2, width: 2, row_step: 28, data, ..packed };
        assert_eq!(cloud.len(), 4);
        assert_eq!(cloud.read_xyz().expect("organised cloud"), pts);
    }

    #[test]
    fn missing_field_and_wrong_datatype_are_errors() {
        let mut cloud = livox_cloud(&PTS, false);
        cloud.fields.retain(|f| f.name != "y");
        let err = cloud.read_xyz().expect_err("no y");
        assert!(matches!(&err, ProtoError::MissingField { name, .. } if name == "y"), "{err}");
        assert!(err.to_string().contains("intensity"), "{err}");

        let mut cloud = livox_cloud(&PTS, false);
        cloud.fields[0].datatype = PointField::UINT16;
        let err = cloud.read_xyz().expect_err("x is u16");
        assert!(matches!(err, ProtoError::FieldDatatype { datatype: 4, datatype_name: "UINT16", .. }), "{err}");
        assert!(err.to_string().contains("UINT16"));
    }

    #[test]
    fn bad_layouts_are_errors_not_panics() {
        let base = livox_cloud(&PTS, false);
        let cases: Vec<(&str, PointCloud2)> = vec![
            ("short data", PointCloud2 { data: base.data[..77].to_vec(), ..base.clone() }),
            ("no data", PointCloud2 { data: Vec::new(), ..base.clone() }),
            ("field beyond point_step", {
                let mut c = base.clone();
                c.fields[2].offset = 24;
                c
            }),
            ("huge offset", {
                let mut c = base.clone();
                c.fields[0].offset = u32::MAX;
                c
            }),
            ("zero point_step", PointCloud2 { point_step: 0, ..base.clone() }),
            ("row_step too small", PointCloud2 { height: 3, width: 1, row_step: 10, ..base.clone() }),
            ("absurd size", PointCloud2 { height: u32::MAX, width: u32::MAX, row_step: u32::MAX, ..base.clone() }),
        ];
        for (what, cloud) in cases {
            let err = cloud.read_xyz().expect_err(what);
            assert!(matches!(err, ProtoError::PointCloudLayout(_)), "{what}: {err}");
        }
    }

    #[test]
    fn cdr_round_trip_is_bytes_not_elements() {
        let cloud = livox_cloud(&PTS, false);
        let bytes = crate::cdr::encode(&cloud).expect("encode");
        // The data is written as one length-prefixed byte block at the end, then is_dense.
        let tail = &bytes[bytes.len() - 1 - cloud.data.len()..bytes.len() - 1];
        assert_eq!(tail, cloud.data.as_slice());
        let back: PointCloud2 = crate::cdr::decode(&bytes).expect("decode");
        assert_eq!(back, cloud);
    }

    #[test]
    fn mono_f32_image() {
        let values: Vec<f32> = (0..6).map(|i| i as f32 * 0.5 - 1.0).collect();
        let img = Image::from_mono_f32(Header::new(3, "base_link"), 2, 3, &values).expect("image");
        assert_eq!((img.height, img.width, img.step), (2, 3, 12));
        assert_eq!(img.encoding, "32FC1");
        assert_eq!(img.to_mono_f32().expect("read"), values);
        assert!(matches!(Image::from_mono_f32(Header::default(), 2, 3, &values[..5]), Err(ProtoError::Image(_))));

        // Big-endian, padded rows.
        let mut data = Vec::new();
        for row in values.chunks(3) {
            for v in row {
                data.extend_from_slice(&v.to_be_bytes());
            }
            data.extend_from_slice(&[0; 4]);
        }
        let padded = Image { is_bigendian: 1, step: 16, data, ..img.clone() };
        assert_eq!(padded.to_mono_f32().expect("padded"), values);

        let short = Image { data: img.data[..20].to_vec(), ..img.clone() };
        assert!(matches!(short.to_mono_f32(), Err(ProtoError::Image(_))));
        let narrow = Image { step: 8, ..img.clone() };
        assert!(matches!(narrow.to_mono_f32(), Err(ProtoError::Image(_))));
        let mono8 = Image { encoding: "mono8".into(), ..img };
        assert!(mono8.to_mono_f32().expect_err("mono8").to_string().contains("mono8"));
    }
}

/// `sensor_msgs/msg/CompressedImage`: an image in a compressed format. dynav carries it only
/// as the (empty) texture of a [`Marker`](super::visualization_msgs::Marker).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// `"jpeg"`, `"png"`, ...
    pub format: String,
    /// The compressed bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}
