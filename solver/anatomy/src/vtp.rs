//! Import of a closed biventricular surface in VTK XML PolyData (`.vtp`), such as Cobiveco's
//! `examples/geo1/heart.vtp`: triangles and a per-point `class` label (1 base, 2 epicardium,
//! 3 LV endocardium, 4 RV endocardium).
//!
//! Supported encodings: DataArray `format="ascii"`, `"binary"` (inline base64) and
//! `"appended"` with `<AppendedData encoding="base64">` or `"raw"`; `header_type` UInt32 or
//! UInt64; `compressor` none or `vtkZLibDataCompressor` (what heart.vtp uses: appended base64,
//! zlib, UInt32 headers); either byte order. Anything else (LZ4 / LZMA compression, several
//! pieces, non-PolyData files) is refused with an error naming the element and the reason.
//! No XML library: the tag grammar VTK writes is small, and scanning it by hand keeps the
//! binary appended section (which is not XML) out of an XML parser.

use crate::fields::{self, TissueRules};
use crate::math::{self, Vec3};
use crate::spatial::PointGrid;
use crate::{AnatomyError, CardiacOrientation, Heart, HeartSource, ParseError, Uvc};
use cardiotwin_solver::VoxelMesh;
use rayon::prelude::*;
use std::collections::HashMap;
use std::f64::consts::{PI, TAU};
use std::path::Path;

/// Coordinates and fibre frame of one voxel of a surface-derived heart.
struct CellCoords {
    tm: f64,
    tv: f32,
    ab: f64,
    rt: f64,
    /// Angle about the RV axis for RV free-wall cells (rt is mapped from it afterwards).
    rv_phi: Option<f64>,
    frame: [[f32; 3]; 3],
}

/// Most points or polygons a surface may declare (a 0.1 mm heart surface has a few million);
/// larger counts are refused before anything is allocated for them.
const MAX_ITEMS: usize = 20_000_000;

/// Distance cap of the class-distance searches, mm.
const FAR_MM: f64 = 40.0;

/// A parsed surface: points (in the file's units), their class and the triangles.
#[derive(Debug, Clone, PartialEq)]
pub struct VtpSurface {
    pub points: Vec<Vec3>,
    pub class: Vec<u8>,
    pub triangles: Vec<[u32; 3]>,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    attrs: HashMap<String, String>,
    /// Names of the enclosing elements, outermost first.
    parents: Vec<String>,
    /// Text up to the element's end tag (inline data).
    text: String,
}

impl Element {
    fn attr(&self, k: &str) -> Option<&str> {
        self.attrs.get(k).map(String::as_str)
    }

    fn label(&self) -> String {
        match self.attr("Name") {
            Some(n) => format!("element <{} Name=\"{}\">", self.name, n),
            None => format!("element <{}>", self.name),
        }
    }
}

/// Scans the XML part: every start tag with its attributes, parents and following text.
fn scan_xml(file: &str, xml: &str) -> Result<(Vec<Element>, Vec<String>), ParseError> {
    let mut out: Vec<Element> = Vec::new();
    let mut stack: Vec<(String, usize)> = Vec::new();
    let mut rest = xml;
    let mut consumed = 0usize;
    let line_of = |pos: usize| xml[..pos.min(xml.len())].matches('\n').count() + 1;
    while let Some(lt) = rest.find('<') {
        let text = &rest[..lt];
        if let Some(&(_, idx)) = stack.last()
            && let Some(e) = out.get_mut(idx)
        {
            e.text.push_str(text);
        }
        let tag_start = consumed + lt;
        let after = &rest[lt..];
        let skip_to = |pat: &str| -> Result<usize, ParseError> {
            after.find(pat).map(|i| i + pat.len()).ok_or_else(|| {
                ParseError::new(
                    file,
                    format!("line {}", line_of(tag_start)),
                    format!(
                        "unterminated `{}` (truncated?)",
                        after.chars().take(4).collect::<String>()
                    ),
                )
            })
        };
        let len = if after.starts_with("<?") {
            skip_to("?>")?
        } else if after.starts_with("<!--") {
            skip_to("-->")?
        } else if after.starts_with("<!") {
            skip_to(">")?
        } else {
            let end = skip_to(">")?;
            let inner = &after[1..end - 1];
            if let Some(name) = inner.strip_prefix('/') {
                let name = name.trim();
                match stack.pop() {
                    Some((open, _)) if open == name => {}
                    Some((open, _)) => {
                        return Err(ParseError::new(
                            file,
                            format!("line {}", line_of(tag_start)),
                            format!("</{name}> closes <{open}>"),
                        ));
                    }
                    None => {
                        return Err(ParseError::new(
                            file,
                            format!("line {}", line_of(tag_start)),
                            format!("stray </{name}>"),
                        ));
                    }
                }
            } else {
                let self_closing = inner.ends_with('/');
                let inner = inner.trim_end_matches('/');
                let (name, attrs) = parse_tag(inner).map_err(|reason| {
                    ParseError::new(file, format!("line {}", line_of(tag_start)), reason)
                })?;
                out.push(Element {
                    name: name.clone(),
                    attrs,
                    parents: stack.iter().map(|(n, _)| n.clone()).collect(),
                    text: String::new(),
                });
                if !self_closing {
                    stack.push((name, out.len() - 1));
                }
            }
            end
        };
        consumed += lt + len;
        rest = &rest[lt + len..];
    }
    Ok((out, stack.into_iter().map(|(n, _)| n).collect()))
}

fn parse_tag(inner: &str) -> Result<(String, HashMap<String, String>), String> {
    let inner = inner.trim();
    let name_end = inner
        .find(|c: char| c.is_whitespace())
        .unwrap_or(inner.len());
    let name = inner[..name_end].to_owned();
    if name.is_empty() {
        return Err("empty tag name".into());
    }
    let mut attrs = HashMap::new();
    let mut s = inner[name_end..].trim_start();
    while !s.is_empty() {
        let eq = s
            .find('=')
            .ok_or_else(|| format!("<{name}>: attribute without `=` near `{s}`"))?;
        let key = s[..eq].trim().to_owned();
        let v = s[eq + 1..].trim_start();
        let q = v
            .chars()
            .next()
            .filter(|c| *c == '"' || *c == '\'')
            .ok_or_else(|| format!("<{name}>: attribute `{key}` is not quoted"))?;
        let close = v[1..]
            .find(q)
            .ok_or_else(|| format!("<{name}>: attribute `{key}` has no closing quote"))?;
        attrs.insert(key, v[1..1 + close].to_owned());
        s = v[close + 2..].trim_start();
    }
    Ok((name, attrs))
}

/// Base64 decoding quartet by quartet, so separately encoded chunks (VTK encodes an array's
/// header and its data apart, each with its own padding) decode as one stream.
struct B64<'a> {
    text: &'a [u8],
    pos: usize,
}

impl<'a> B64<'a> {
    fn val(c: u8) -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => u32::from(c - b'A'),
            b'a'..=b'z' => u32::from(c - b'a') + 26,
            b'0'..=b'9' => u32::from(c - b'0') + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        })
    }

    /// Appends decoded bytes to `out` until it holds `want` bytes.
    fn fill(&mut self, out: &mut Vec<u8>, want: usize) -> Result<(), String> {
        while out.len() < want {
            let mut q = [0u8; 4];
            let mut k = 0;
            while k < 4 {
                let Some(&c) = self.text.get(self.pos) else {
                    return Err(format!(
                        "base64 data ends after {} of {want} bytes (truncated)",
                        out.len()
                    ));
                };
                self.pos += 1;
                if c.is_ascii_whitespace() {
                    continue;
                }
                q[k] = c;
                k += 1;
            }
            let pad = q.iter().rev().take_while(|&&c| c == b'=').count();
            if pad > 2 {
                return Err("bad base64 padding".into());
            }
            let mut v = 0u32;
            for &c in &q[..4 - pad] {
                v = (v << 6)
                    | Self::val(c).ok_or_else(|| format!("`{}` is not base64", c as char))?;
            }
            v <<= 6 * pad as u32;
            let bytes = [(v >> 16) as u8, (v >> 8) as u8, v as u8];
            out.extend_from_slice(&bytes[..3 - pad]);
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Encoding {
    little_endian: bool,
    header_u64: bool,
    zlib: bool,
}

/// A byte source for one array: base64 text or raw bytes, read sequentially.
enum Source<'a> {
    B64(B64<'a>, Vec<u8>),
    Raw(&'a [u8], usize),
}

impl Source<'_> {
    fn take(&mut self, n: usize) -> Result<Vec<u8>, String> {
        match self {
            Source::B64(d, buf) => {
                d.fill(buf, n)?;
                Ok(buf.drain(..n).collect())
            }
            Source::Raw(b, pos) => {
                let end = pos
                    .checked_add(n)
                    .filter(|&e| e <= b.len())
                    .ok_or_else(|| {
                        format!(
                            "raw data ends after {} of {} bytes (truncated)",
                            b.len().saturating_sub(*pos),
                            n
                        )
                    })?;
                let v = b[*pos..end].to_vec();
                *pos = end;
                Ok(v)
            }
        }
    }
}

fn read_uint(b: &[u8], le: bool) -> u64 {
    let mut v = 0u64;
    if le {
        for (i, &x) in b.iter().enumerate() {
            v |= u64::from(x) << (8 * i);
        }
    } else {
        for &x in b {
            v = (v << 8) | u64::from(x);
        }
    }
    v
}

/// Reads one binary array (header + data, possibly zlib-compressed) from `src`.
fn read_binary(
    src: &mut Source<'_>,
    enc: Encoding,
    expect_bytes: usize,
) -> Result<Vec<u8>, String> {
    let hs = if enc.header_u64 { 8 } else { 4 };
    let word = |src: &mut Source<'_>| -> Result<u64, String> {
        Ok(read_uint(&src.take(hs)?, enc.little_endian))
    };
    let limit = 1u64 << 34;
    if !enc.zlib {
        let n = word(src)?;
        if n != expect_bytes as u64 {
            return Err(format!("header says {n} bytes, expected {expect_bytes}"));
        }
        return src.take(expect_bytes);
    }
    let nblocks = word(src)?;
    let block = word(src)?;
    let last = word(src)?;
    if nblocks > limit / block.max(1) || block > limit {
        return Err(format!(
            "implausible compression header ({nblocks} blocks of {block} bytes)"
        ));
    }
    let sizes: Vec<u64> = (0..nblocks).map(|_| word(src)).collect::<Result<_, _>>()?;
    let total: u64 = if nblocks == 0 {
        0
    } else {
        (nblocks - 1) * block + if last == 0 { block } else { last }
    };
    if total != expect_bytes as u64 {
        return Err(format!(
            "compressed array holds {total} bytes, expected {expect_bytes}"
        ));
    }
    let mut out = Vec::with_capacity(expect_bytes);
    for (k, &cs) in sizes.iter().enumerate() {
        if cs > limit {
            return Err(format!("implausible compressed block size {cs}"));
        }
        let comp = src.take(cs as usize)?;
        // Limit each block to the size the header promises: a corrupt stream cannot balloon.
        let data = miniz_oxide::inflate::decompress_to_vec_zlib_with_limit(&comp, block as usize)
            .map_err(|e| format!("zlib block {k}: {e:?} (corrupt or truncated)"))?;
        out.extend_from_slice(&data);
    }
    if out.len() != expect_bytes {
        return Err(format!(
            "decompressed {} bytes, expected {expect_bytes}",
            out.len()
        ));
    }
    Ok(out)
}

fn type_size(t: &str) -> Option<usize> {
    Some(match t {
        "Int8" | "UInt8" => 1,
        "Int16" | "UInt16" => 2,
        "Int32" | "UInt32" | "Float32" => 4,
        "Int64" | "UInt64" | "Float64" => 8,
        _ => return None,
    })
}

fn decode_values(bytes: &[u8], t: &str, le: bool) -> Vec<f64> {
    let sz = type_size(t).unwrap_or(1);
    bytes
        .chunks_exact(sz)
        .map(|c| {
            let u = read_uint(c, le);
            match t {
                "Int8" => f64::from(u as u8 as i8),
                "Int16" => f64::from(u as u16 as i16),
                "Int32" => f64::from(u as u32 as i32),
                "Int64" => (u as i64) as f64,
                "Float32" => f64::from(f32::from_bits(u as u32)),
                "Float64" => f64::from_bits(u),
                _ => u as f64,
            }
        })
        .collect()
}

struct Ctx<'a> {
    file: &'a str,
    enc: Encoding,
    appended: Option<Appended<'a>>,
}

impl Ctx<'_> {
    fn array(&self, e: &Element, count: usize) -> Result<Vec<f64>, ParseError> {
        let err = |r: String| ParseError::new(self.file, e.label(), r);
        let t = e
            .attr("type")
            .ok_or_else(|| err("no `type` attribute".into()))?;
        let sz = type_size(t).ok_or_else(|| err(format!("unsupported type `{t}`")))?;
        let format = e.attr("format").unwrap_or("ascii");
        let values = match format {
            "ascii" => {
                let mut v = Vec::with_capacity(count);
                for (k, tok) in e.text.split_ascii_whitespace().enumerate() {
                    let x: f64 = tok
                        .parse()
                        .map_err(|_| err(format!("value {} `{tok}` is not a number", k + 1)))?;
                    v.push(x);
                }
                v
            }
            "binary" => {
                let mut src = Source::B64(
                    B64 {
                        text: e.text.trim().as_bytes(),
                        pos: 0,
                    },
                    Vec::new(),
                );
                decode_values(
                    &read_binary(&mut src, self.enc, count * sz).map_err(err)?,
                    t,
                    self.enc.little_endian,
                )
            }
            "appended" => {
                let (data, base64) = self.appended.ok_or_else(|| {
                    err("format `appended` but the file has no <AppendedData>".into())
                })?;
                let off: usize = e
                    .attr("offset")
                    .and_then(|o| o.trim().parse().ok())
                    .ok_or_else(|| err("appended array without a numeric `offset`".into()))?;
                if off > data.len() {
                    return Err(err(format!(
                        "offset {off} beyond the appended data ({} bytes; truncated?)",
                        data.len()
                    )));
                }
                let mut src = if base64 {
                    Source::B64(
                        B64 {
                            text: &data[off..],
                            pos: 0,
                        },
                        Vec::new(),
                    )
                } else {
                    Source::Raw(&data[off..], 0)
                };
                decode_values(
                    &read_binary(&mut src, self.enc, count * sz).map_err(err)?,
                    t,
                    self.enc.little_endian,
                )
            }
            other => return Err(err(format!("unsupported format `{other}`"))),
        };
        if values.len() != count {
            return Err(err(format!("{} values, expected {count}", values.len())));
        }
        if let Some(k) = values.iter().position(|v| !v.is_finite()) {
            return Err(err(format!("value {} is not finite", k + 1)));
        }
        Ok(values)
    }
}

impl VtpSurface {
    /// Parses a VTK XML PolyData file from its bytes; `file` names it in errors.
    pub fn parse(file: &str, bytes: &[u8]) -> Result<Self, ParseError> {
        let (xml_bytes, appended) = split_appended(file, bytes)?;
        let xml = std::str::from_utf8(xml_bytes).map_err(|e| {
            ParseError::new(
                file,
                format!("byte {}", e.valid_up_to()),
                "XML part is not UTF-8",
            )
        })?;
        let (els, open) = scan_xml(file, xml)?;
        if appended.is_none()
            && let Some(name) = open.last()
        {
            return Err(ParseError::new(
                file,
                "end of file",
                format!("<{name}> is never closed (truncated)"),
            ));
        }
        let root = els.iter().find(|e| e.name == "VTKFile").ok_or_else(|| {
            ParseError::new(file, "start", "no <VTKFile> element (not a VTK XML file)")
        })?;
        let enc = encoding_of(file, root)?;
        let (n_points, n_polys) = piece_counts(file, &els)?;
        let ctx = Ctx {
            file,
            enc,
            appended,
        };
        Ok(Self {
            points: read_points(&ctx, &els, n_points)?,
            class: read_class(&ctx, &els, n_points)?,
            triangles: read_triangles(&ctx, &els, n_points, n_polys)?,
        })
    }

    /// Reads everything from `reader` and parses it; `file` names it in errors.
    pub fn from_reader<R: std::io::Read>(file: &str, mut reader: R) -> Result<Self, AnatomyError> {
        let mut bytes = Vec::new();
        reader
            .read_to_end(&mut bytes)
            .map_err(|e| AnatomyError::io(Path::new(file), e))?;
        Ok(Self::parse(file, &bytes)?)
    }

    /// Reads and parses a file; errors name the path.
    pub fn from_path(path: &Path) -> Result<Self, AnatomyError> {
        let bytes = std::fs::read(path).map_err(|e| AnatomyError::io(path, e))?;
        Ok(Self::parse(&path.display().to_string(), &bytes)?)
    }

    /// Voxelises the closed surface at `spacing_mm`, with `mm_per_unit` converting the file's
    /// coordinates to mm (1 for heart.vtp). A voxel centre is myocardium when a ray along +z
    /// from it crosses the surface an odd number of times (columns of centres are filled
    /// between successive crossings; rays sit at a tiny fixed offset so they miss edges and
    /// vertices). Coordinates from the class labels, with distances to the nearest point of
    /// each class (d_lv, d_rv, d_epi):
    /// - tv = 0 where d_lv <= d_rv;
    /// - tm = d_out / (d_endo + d_out) with d_endo = min(d_lv, d_rv) and
    ///   d_out = min(d_epi, |d_lv - d_rv| / 2): 1 on an endocardium, 0 on the epicardium and
    ///   on the septal mid-surface (where d_lv = d_rv), as in Cobiveco;
    /// - ab: projection on the long axis from the apex (the epicardial point farthest from
    ///   the base centroid) to the base centroid, in [0, 1];
    /// - rt: angle about the long axis through the LV cavity centroid (LV and septum: 0 at
    ///   +120 deg from the RV-to-LV direction, 1/3 lateral, 2/3 at -120 deg) or through the RV
    ///   cavity centroid (RV free wall: 0..2/3 between the 2nd and 98th percentile angles of the
    ///   free wall, its two junctions).
    ///
    /// Fibres follow [`fields::fibre_frame`] with the transmural direction pointing from the
    /// nearest endocardial point toward the nearest outer one.
    pub fn voxelise(&self, spacing_mm: f64, mm_per_unit: f64) -> Result<Heart, AnatomyError> {
        AnatomyError::check_range("spacing_mm", spacing_mm, 0.1, 5.0, "must be 0.1..5 mm")?;
        AnatomyError::check_range("mm_per_unit", mm_per_unit, 1e-6, 1e6, "must be positive")?;
        let h = spacing_mm;
        let pts: Vec<Vec3> = self
            .points
            .iter()
            .map(|&p| math::scale(p, mm_per_unit))
            .collect();
        let (origin, dims) = crate::parametric::voxel_grid(pts.iter().copied(), h)?;
        let (nx, ny) = (dims[0] as usize, dims[1] as usize);
        let mut hits: Vec<Vec<f64>> = vec![Vec::new(); nx * ny];
        let (ox, oy) = (1.234_567e-4 * h, 2.345_671e-4 * h);
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| pts[i as usize]);
            let det = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1]);
            if det.abs() < 1e-18 {
                continue; // parallel to the rays
            }
            let i0 = (((a[0].min(b[0]).min(c[0]) - ox - origin[0]) / h)
                .ceil()
                .max(0.0)) as usize;
            let i1 = (((a[0].max(b[0]).max(c[0]) - ox - origin[0]) / h).floor()) as usize;
            let j0 = (((a[1].min(b[1]).min(c[1]) - oy - origin[1]) / h)
                .ceil()
                .max(0.0)) as usize;
            let j1 = (((a[1].max(b[1]).max(c[1]) - oy - origin[1]) / h).floor()) as usize;
            for j in j0..=j1.min(ny - 1) {
                for i in i0..=i1.min(nx - 1) {
                    let x = origin[0] + h * i as f64 + ox;
                    let y = origin[1] + h * j as f64 + oy;
                    let u = ((x - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (y - a[1])) / det;
                    let v = ((b[0] - a[0]) * (y - a[1]) - (x - a[0]) * (b[1] - a[1])) / det;
                    if u >= 0.0 && v >= 0.0 && u + v <= 1.0 {
                        hits[i + nx * j].push(a[2] + u * (b[2] - a[2]) + v * (c[2] - a[2]));
                    }
                }
            }
        }
        let mut odd = 0usize;
        let mut with_hits = 0usize;
        let mut ijk = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                let col = &mut hits[i + nx * j];
                if col.is_empty() {
                    continue;
                }
                with_hits += 1;
                col.sort_by(f64::total_cmp);
                if col.len() % 2 == 1 {
                    odd += 1;
                    continue;
                }
                for pair in col.chunks_exact(2) {
                    let k0 = ((pair[0] - origin[2]) / h).ceil().max(0.0) as u32;
                    let k1 = ((pair[1] - origin[2]) / h).floor().max(-1.0);
                    if k1 < 0.0 {
                        continue;
                    }
                    for k in k0..=(k1 as u32).min(dims[2] - 1) {
                        ijk.push([i as u32, j as u32, k]);
                    }
                }
            }
        }
        if odd * 100 > with_hits {
            return Err(AnatomyError::Degenerate(
                "surface is not closed (many rays cross it an odd number of times)",
            ));
        }
        ijk.sort_by_key(|p| (p[2], p[1], p[0]));
        ijk.dedup();
        if ijk.is_empty() {
            return Err(AnatomyError::Degenerate("no voxel inside the surface"));
        }
        let mut mesh = VoxelMesh::from_active_cells(h, origin, dims, ijk)?;
        let uvc = self.coordinates(&pts, &mut mesh)?;
        let orientation = self.orientation(&pts)?;
        Heart::assemble(
            "vtp-surface".to_owned(),
            HeartSource::VtpSurface {
                points: self.points.len(),
                triangles: self.triangles.len(),
            },
            None,
            None,
            mesh,
            uvc,
            orientation,
            &TissueRules::default(),
        )
    }

    fn class_points(&self, pts: &[Vec3], k: u8) -> Vec<Vec3> {
        pts.iter()
            .zip(&self.class)
            .filter(|(_, c)| **c == k)
            .map(|(p, _)| *p)
            .collect()
    }

    fn frame(&self, pts: &[Vec3]) -> Result<(Vec3, Vec3, Vec3, Vec3, Vec3), AnatomyError> {
        let mean = |v: &[Vec3]| -> Option<Vec3> {
            (!v.is_empty()).then(|| {
                math::scale(
                    v.iter().fold([0.0; 3], |a, &b| math::add(a, b)),
                    1.0 / v.len() as f64,
                )
            })
        };
        let base = mean(&self.class_points(pts, 1))
            .ok_or(AnatomyError::Degenerate("no base (class 1) points"))?;
        let epi = self.class_points(pts, 2);
        let apex = epi
            .iter()
            .copied()
            .max_by(|a, b| {
                math::norm(math::sub(*a, base)).total_cmp(&math::norm(math::sub(*b, base)))
            })
            .ok_or(AnatomyError::Degenerate("no epicardial (class 2) points"))?;
        let lv = mean(&self.class_points(pts, 3)).ok_or(AnatomyError::Degenerate(
            "no LV endocardial (class 3) points",
        ))?;
        let rv = mean(&self.class_points(pts, 4)).ok_or(AnatomyError::Degenerate(
            "no RV endocardial (class 4) points",
        ))?;
        Ok((base, apex, lv, rv, math::sub(base, apex)))
    }

    fn orientation(&self, pts: &[Vec3]) -> Result<CardiacOrientation, AnatomyError> {
        let (_, _, lv, rv, axis) = self.frame(pts)?;
        CardiacOrientation::from_axes(axis, math::sub(lv, rv))
    }

    fn coordinates(&self, pts: &[Vec3], mesh: &mut VoxelMesh) -> Result<Uvc, AnatomyError> {
        let (base, apex, lv_c, rv_c, axis) = self.frame(pts)?;
        let z = math::normalise(axis).ok_or(AnatomyError::Degenerate("long axis"))?;
        let x = math::normalise(math::reject(math::sub(lv_c, rv_c), z))
            .ok_or(AnatomyError::Degenerate("RV-to-LV direction"))?;
        let y = math::cross(z, x);
        let length = math::dot(math::sub(base, apex), z);
        let (epi, lvp, rvp) = (
            self.class_points(pts, 2),
            self.class_points(pts, 3),
            self.class_points(pts, 4),
        );
        let cell = (2.0 * mesh.spacing_mm).max(3.0);
        // Both endocardia in one grid: the nearest endocardial point gives the ventricle and
        // d_endo in one search; the other ventricle is then only needed within
        // d_endo + 2 d_epi (beyond that the septal term cannot beat d_epi).
        let endo: Vec<Vec3> = lvp.iter().chain(&rvp).copied().collect();
        let (g_epi, g_endo, g_lv, g_rv) = (
            PointGrid::new(&epi, cell),
            PointGrid::new(&endo, cell),
            PointGrid::new(&lvp, cell),
            PointGrid::new(&rvp, cell),
        );
        let far = FAR_MM;
        let n = mesh.len();
        let centre = |c: usize| mesh.centre_mm(c);
        let per_cell: Vec<CellCoords> = (0..n)
            .into_par_iter()
            .map(|c| {
                let p = centre(c);
                // No epicardial point within FAR_MM: count it FAR_MM away toward the apex
                // (used only for the transmural direction).
                let (qe, de) = g_epi
                    .nearest(p, far)
                    .map(|(i, d)| (epi[i], d))
                    .unwrap_or_else(|| {
                        let dir = math::normalise(math::sub(apex, p)).unwrap_or([0.0, 0.0, 1.0]);
                        (math::add(p, math::scale(dir, far)), far)
                    });
                let (q_endo, d_endo, lv_side) = match g_endo.nearest(p, far) {
                    Some((i, d)) => (endo[i], d, i < lvp.len()),
                    None => {
                        let dir = math::normalise(math::sub(p, lv_c)).unwrap_or([0.0, 0.0, 1.0]);
                        (math::sub(p, math::scale(dir, far)), far, true)
                    }
                };
                let other = if lv_side { &g_rv } else { &g_lv };
                let d_sep = other
                    .nearest(p, d_endo + 2.0 * de)
                    .map_or(f64::INFINITY, |(_, d)| 0.5 * (d - d_endo).abs());
                let septal = d_sep < de;
                let d_out = de.min(d_sep);
                let tm = if d_endo + d_out > 1e-12 {
                    d_out / (d_endo + d_out)
                } else {
                    1.0
                };
                let ab = (math::dot(math::sub(p, apex), z) / length).clamp(0.0, 1.0);
                // LV and septum: rt now; RV free wall: its angle, mapped after all are known.
                let (rt, rv_phi) = if lv_side || septal {
                    let r = math::sub(p, lv_c);
                    let th = math::dot(r, y).atan2(math::dot(r, x));
                    (
                        ((2.0 * PI / 3.0 - th).rem_euclid(TAU) / TAU).min(1.0 - 1e-6),
                        None,
                    )
                } else {
                    let r = math::sub(p, rv_c);
                    (
                        0.0,
                        Some(math::dot(r, y).atan2(math::dot(r, x)).rem_euclid(TAU)),
                    )
                };
                let away = math::normalise(math::sub(p, q_endo));
                let toward = if septal {
                    None
                } else {
                    math::normalise(math::sub(qe, p))
                };
                let outward = match (away, toward) {
                    (Some(a), Some(t)) => math::add(a, t),
                    (Some(a), None) => a,
                    (None, Some(t)) => t,
                    (None, None) => math::sub(p, if lv_side { lv_c } else { rv_c }),
                };
                let fr = fields::fibre_frame(outward, z, tm).unwrap_or([
                    [1.0, 0.0, 0.0],
                    [0.0, 1.0, 0.0],
                    [0.0, 0.0, 1.0],
                ]);
                CellCoords {
                    tm,
                    tv: if lv_side { 0.0 } else { 1.0 },
                    ab,
                    rt,
                    rv_phi,
                    frame: fr,
                }
            })
            .collect();
        let mut uvc = Uvc::with_len(n);
        let mut rv_free: Vec<(usize, f64)> = Vec::new();
        for (c, cc) in per_cell.into_iter().enumerate() {
            uvc.tm[c] = cc.tm.clamp(0.0, 1.0) as f32;
            uvc.tv[c] = cc.tv;
            uvc.ab[c] = cc.ab as f32;
            uvc.rt[c] = cc.rt as f32;
            if let Some(phi) = cc.rv_phi {
                rv_free.push((c, phi));
            }
            mesh.fibre[c] = cc.frame[0];
            mesh.sheet[c] = cc.frame[1];
            mesh.normal[c] = cc.frame[2];
        }
        if !rv_free.is_empty() {
            let mut phis: Vec<f64> = rv_free.iter().map(|&(_, f)| f).collect();
            phis.sort_by(f64::total_cmp);
            let pick = |q: f64| phis[((phis.len() - 1) as f64 * q).round() as usize];
            let (p0, p1) = (pick(0.02), pick(0.98));
            let span = (p1 - p0).max(1e-6);
            for (c, phi) in rv_free {
                uvc.rt[c] = (2.0 / 3.0 * (phi - p0) / span).clamp(0.0, 2.0 / 3.0) as f32;
            }
        }
        Ok(uvc)
    }
}

/// The appended data after `_` and whether it is base64 (else raw).
type Appended<'a> = (&'a [u8], bool);

/// How the file's arrays are stored: byte order, header width, compression.
fn encoding_of(file: &str, root: &Element) -> Result<Encoding, ParseError> {
    let rerr = |r: String| ParseError::new(file, "element <VTKFile>", r);
    if root.attr("type") != Some("PolyData") {
        return Err(rerr(format!(
            "type `{}` is not PolyData",
            root.attr("type").unwrap_or("")
        )));
    }
    let little_endian = match root.attr("byte_order").unwrap_or("LittleEndian") {
        "LittleEndian" => true,
        "BigEndian" => false,
        o => return Err(rerr(format!("unknown byte_order `{o}`"))),
    };
    let header_u64 = match root.attr("header_type").unwrap_or("UInt32") {
        "UInt32" => false,
        "UInt64" => true,
        o => return Err(rerr(format!("unsupported header_type `{o}`"))),
    };
    let zlib = match root.attr("compressor") {
        None | Some("") => false,
        Some("vtkZLibDataCompressor") => true,
        Some(o) => {
            return Err(rerr(format!(
                "unsupported compressor `{o}` (only vtkZLibDataCompressor)"
            )));
        }
    };
    Ok(Encoding {
        little_endian,
        header_u64,
        zlib,
    })
}

/// The points and polygons of the one `<Piece>`, checked against the limits.
fn piece_counts(file: &str, els: &[Element]) -> Result<(usize, usize), ParseError> {
    let pieces: Vec<&Element> = els.iter().filter(|e| e.name == "Piece").collect();
    if pieces.len() != 1 {
        return Err(ParseError::new(
            file,
            "element <PolyData>",
            format!("{} pieces; exactly one is supported", pieces.len()),
        ));
    }
    let piece = pieces[0];
    let count =
        |k: &str| -> Result<usize, ParseError> {
            piece.attr(k).unwrap_or("0").trim().parse().map_err(|_| {
                ParseError::new(file, "element <Piece>", format!("`{k}` is not a count"))
            })
        };
    let n_points = count("NumberOfPoints")?;
    let n_polys = count("NumberOfPolys")?;
    if n_points == 0 || n_polys == 0 {
        return Err(ParseError::new(
            file,
            "element <Piece>",
            "no points or no polygons",
        ));
    }
    if n_points > MAX_ITEMS || n_polys > MAX_ITEMS {
        return Err(ParseError::new(
            file,
            "element <Piece>",
            format!("{n_points} points / {n_polys} polygons exceed the limit of {MAX_ITEMS}"),
        ));
    }
    Ok((n_points, n_polys))
}

/// The `<DataArray>` directly inside `parent` (named `name`, when given), or the error that
/// names what is missing.
fn data_array<'e>(
    ctx: &Ctx<'_>,
    els: &'e [Element],
    parent: &str,
    name: Option<&str>,
    what: &str,
) -> Result<&'e Element, ParseError> {
    els.iter()
        .find(|e| {
            e.name == "DataArray"
                && e.parents.last().map(String::as_str) == Some(parent)
                && name.is_none_or(|n| e.attr("Name") == Some(n))
        })
        .ok_or_else(|| ParseError::new(ctx.file, "element <Piece>", format!("no {what} array")))
}

fn read_points(ctx: &Ctx<'_>, els: &[Element], n_points: usize) -> Result<Vec<Vec3>, ParseError> {
    let pts_el = data_array(ctx, els, "Points", None, "Points")?;
    if pts_el.attr("NumberOfComponents").unwrap_or("1").trim() != "3" {
        return Err(ParseError::new(
            ctx.file,
            pts_el.label(),
            "points need NumberOfComponents=\"3\"",
        ));
    }
    let p = ctx.array(pts_el, 3 * n_points)?;
    Ok(p.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
}

/// The point class (1..4) of every point.
fn read_class(ctx: &Ctx<'_>, els: &[Element], n_points: usize) -> Result<Vec<u8>, ParseError> {
    let cls_el = data_array(ctx, els, "PointData", Some("class"), "PointData `class`")?;
    ctx.array(cls_el, n_points)?
        .into_iter()
        .enumerate()
        .map(|(i, v)| {
            if [1.0, 2.0, 3.0, 4.0].contains(&v) {
                Ok(v as u8)
            } else {
                Err(ParseError::new(
                    ctx.file,
                    cls_el.label(),
                    format!("point {i} has class {v}, expected 1..4"),
                ))
            }
        })
        .collect()
}

/// The polygons, fanned into triangles, every index checked.
fn read_triangles(
    ctx: &Ctx<'_>,
    els: &[Element],
    n_points: usize,
    n_polys: usize,
) -> Result<Vec<[u32; 3]>, ParseError> {
    let file = ctx.file;
    let off_el = data_array(ctx, els, "Polys", Some("offsets"), "Polys offsets")?;
    let offsets = ctx.array(off_el, n_polys)?;
    let n_conn = offsets.last().copied().unwrap_or(0.0);
    if n_conn < 0.0 || n_conn.fract() != 0.0 || n_conn > 10.0 * MAX_ITEMS as f64 {
        return Err(ParseError::new(
            file,
            off_el.label(),
            format!("last offset {n_conn} is not a count"),
        ));
    }
    let con_el = data_array(
        ctx,
        els,
        "Polys",
        Some("connectivity"),
        "Polys connectivity",
    )?;
    let conn = ctx.array(con_el, n_conn as usize)?;
    let mut triangles = Vec::with_capacity(n_polys);
    let mut start = 0usize;
    for (k, &o) in offsets.iter().enumerate() {
        let end = o as usize;
        if end < start + 3 || end > conn.len() {
            return Err(ParseError::new(
                file,
                off_el.label(),
                format!("polygon {k} has offsets {start}..{end}"),
            ));
        }
        let ids: Vec<u32> = conn[start..end]
            .iter()
            .map(|&v| {
                if v >= 0.0 && (v as usize) < n_points && v.fract() == 0.0 {
                    Ok(v as u32)
                } else {
                    Err(ParseError::new(
                        file,
                        con_el.label(),
                        format!("polygon {k} refers to point {v} of {n_points}"),
                    ))
                }
            })
            .collect::<Result<_, _>>()?;
        for w in 1..ids.len() - 1 {
            triangles.push([ids[0], ids[w], ids[w + 1]]);
        }
        start = end;
    }
    Ok(triangles)
}

/// Splits the file into its XML part and the appended data after `_` (if any), with whether
/// the appended data is base64.
fn split_appended<'a>(
    file: &str,
    bytes: &'a [u8],
) -> Result<(&'a [u8], Option<Appended<'a>>), ParseError> {
    let Some(start) = find(bytes, b"<AppendedData") else {
        return Ok((bytes, None));
    };
    let rel_gt = find(&bytes[start..], b">")
        .ok_or_else(|| ParseError::new(file, "element <AppendedData>", "unterminated tag"))?;
    let tag = std::str::from_utf8(&bytes[start + 1..start + rel_gt])
        .map_err(|_| ParseError::new(file, "element <AppendedData>", "tag is not UTF-8"))?;
    let (_, attrs) = parse_tag(tag.trim_end_matches('/'))
        .map_err(|r| ParseError::new(file, "element <AppendedData>", r))?;
    let base64 = match attrs.get("encoding").map(String::as_str) {
        Some("base64") => true,
        Some("raw") => false,
        other => {
            return Err(ParseError::new(
                file,
                "element <AppendedData>",
                format!("unsupported encoding `{}`", other.unwrap_or("(none)")),
            ));
        }
    };
    let mut pos = start + rel_gt + 1;
    while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
        pos += 1;
    }
    if bytes.get(pos) != Some(&b'_') {
        return Err(ParseError::new(
            file,
            "element <AppendedData>",
            "data does not start with `_` (truncated?)",
        ));
    }
    let data_start = pos + 1;
    let data_end = rfind(bytes, b"</AppendedData>")
        .filter(|&e| e >= data_start)
        .ok_or_else(|| {
            ParseError::new(
                file,
                "element <AppendedData>",
                "no </AppendedData> end tag (file truncated)",
            )
        })?;
    let mut data = &bytes[data_start..data_end];
    if base64 {
        while let Some((last, rest)) = data.split_last() {
            if last.is_ascii_whitespace() {
                data = rest
            } else {
                break;
            }
        }
    }
    Ok((&bytes[..start], Some((data, base64))))
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

fn rfind(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).rposition(|w| w == needle)
}
