//! `POST /v1/register` as multipart/form-data: the parts `source` and `target` are clouds as
//! packed float32 records (a KITTI .bin as is), `layout` names their layout (xyzi by default),
//! `options` is the JSON object of a JSON request's `options`, `model` names the served model
//! that detects both (the default when absent or empty), and `id` is echoed.

use crate::cloud::PointCloud;

use super::ServeError;
use super::register::RegisterOptionsBody;
use super::wire::{self, Layout};

/// A registration request from either body kind: two clouds and the options.
#[derive(Debug)]
pub struct RegisterInput {
    pub id: Option<String>,
    pub source: PointCloud,
    pub target: PointCloud,
    pub options: RegisterOptionsBody,
    /// The served model that detects both clouds; `None` = the default model.
    pub model: Option<String>,
    /// How the clouds are named in messages (`source.points` in JSON, `source` as a part).
    pub fields: [String; 2],
}

fn malformed(field: &str, detail: impl Into<String>) -> ServeError {
    ServeError::Malformed {
        field: field.to_string(),
        detail: detail.into(),
    }
}

/// The boundary of a multipart/form-data content type, if it is one.
pub fn boundary(content_type: &str) -> Option<Result<String, ServeError>> {
    let essence = content_type.split(';').next()?.trim().to_ascii_lowercase();
    (essence == "multipart/form-data").then(|| {
        multer::parse_boundary(content_type)
            .map_err(|e| malformed("content-type", format!("multipart without a boundary: {e}")))
    })
}

/// Reads the parts of a multipart body already bounded by the body limit.
pub async fn register_input(
    body: Vec<u8>,
    boundary: String,
    max_points: usize,
) -> Result<RegisterInput, ServeError> {
    let stream = futures::stream::once(async move { Ok::<_, std::io::Error>(body) });
    let mut parts = multer::Multipart::new(stream, boundary);
    let mut id = None;
    let mut model = None;
    let mut layout = Layout::Xyzi;
    let mut options = RegisterOptionsBody::default();
    let (mut source, mut target) = (None, None);
    let mut seen = std::collections::HashSet::new();
    let broken = |e: multer::Error| malformed("body", format!("multipart: {e}"));
    while let Some(part) = parts.next_field().await.map_err(broken)? {
        let name = part.name().unwrap_or("").to_string();
        if !seen.insert(name.clone()) {
            return Err(malformed(&name, "the part is given twice"));
        }
        let data = part.bytes().await.map_err(broken)?;
        let text = |data: &[u8]| {
            std::str::from_utf8(data)
                .map(str::to_string)
                .map_err(|_| malformed(&name, "not UTF-8 text"))
        };
        match name.as_str() {
            "source" => source = Some(data),
            "target" => target = Some(data),
            "options" => {
                options = serde_json::from_slice(&data)
                    .map_err(|e| malformed("options", format!("invalid JSON: {e}")))?;
            }
            "layout" => layout = Layout::parse(text(&data)?.trim(), "layout")?,
            "id" => id = Some(text(&data)?),
            "model" => model = Some(text(&data)?.trim().to_string()),
            _ => {
                return Err(malformed(
                    &name,
                    "unknown part (expected source, target, layout, options, model, id)",
                ));
            }
        }
    }
    let cloud = |data: Option<&[u8]>, field: &str| -> Result<PointCloud, ServeError> {
        let data = data.ok_or_else(|| malformed(field, "the part is missing"))?;
        wire::decode_cloud(data, layout, max_points, field)
    };
    Ok(RegisterInput {
        id,
        source: cloud(source.as_deref(), "source")?,
        target: cloud(target.as_deref(), "target")?,
        options,
        model,
        fields: ["source".into(), "target".into()],
    })
}
