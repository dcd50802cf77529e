//! The horizontal geofence (`[fence]`), sans-IO: positions in, a breach or a return out.
//!
//! An inclusion fence: the vehicle must stay inside a circle or a polygon, given in local NED
//! metres or in degrees (converted once, at load, through `[gcs.origin]`). Leaving it trips
//! the configured action once (`hold`, the default: HOLD where the vehicle is; `disarm`; or
//! `report`: a STATUSTEXT only); coming back inside clears it, and the next exit trips again.
//!
//! ```toml
//! [fence]
//! action = "hold"                                   # "hold", "disarm" or "report"
//! circle = { center = { north_m = 0.0, east_m = 0.0 }, radius_m = 150.0 }
//! # or a polygon (at least 3 vertices, in order), local or global:
//! # polygon = [{ latitude_deg = 47.0, longitude_deg = 8.0 }, ...]
//! ```

use serde::{Deserialize, Serialize};

use super::mission::GeoOrigin;
use crate::validation::{self, ValidationError};

/// What a breach does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FenceAction {
    Report,
    #[default]
    Hold,
    Disarm,
}

/// A point in local NED metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalPoint {
    pub north_m: f64,
    pub east_m: f64,
}

/// A fence point: local (`north_m`, `east_m`) or global (`latitude_deg`, `longitude_deg`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum FencePoint {
    Local(LocalPoint),
    Global(GeoOrigin),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircleConfig {
    pub center: FencePoint,
    pub radius_m: f64,
}

/// `[fence]` of the service configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FenceConfig {
    #[serde(default)]
    pub action: FenceAction,
    #[serde(default)]
    pub circle: Option<CircleConfig>,
    #[serde(default)]
    pub polygon: Option<Vec<FencePoint>>,
}

/// The fence's shape in local NED metres.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Circle { center: [f64; 2], radius_m: f64 },
    Polygon(Vec<[f64; 2]>),
}

/// A fence, resolved to local NED.
#[derive(Debug, Clone, PartialEq)]
pub struct Fence {
    pub shape: Shape,
    pub action: FenceAction,
}

fn resolve_point(
    key: &str,
    point: &FencePoint,
    origin: Option<&GeoOrigin>,
) -> Result<[f64; 2], String> {
    match point {
        FencePoint::Local(p) => {
            if p.north_m.is_finite() && p.east_m.is_finite() {
                Ok([p.north_m, p.east_m])
            } else {
                let value = format!("({}, {})", p.north_m, p.east_m);
                Err(ValidationError::new(key, value, "must be numbers").into())
            }
        }
        FencePoint::Global(g) => {
            g.validate(key)?;
            let origin = origin.ok_or_else(|| {
                format!("{key}: a point in degrees needs [gcs.origin] (or --gcs-origin)")
            })?;
            Ok(origin.to_local(g.latitude_deg, g.longitude_deg))
        }
    }
}

impl FenceConfig {
    /// The fence in local NED; the message names the bad key and value.
    pub fn resolve(&self, origin: Option<&GeoOrigin>) -> Result<Fence, String> {
        let shape = match (&self.circle, &self.polygon) {
            (Some(circle), None) => {
                let center = resolve_point("fence.circle.center", &circle.center, origin)?;
                let radius_m = validation::positive("fence.circle.radius_m", circle.radius_m)?;
                Shape::Circle { center, radius_m }
            }
            (None, Some(points)) => {
                if points.len() < 3 {
                    return Err(format!(
                        "fence.polygon: {} vertices, needs at least 3",
                        points.len()
                    ));
                }
                let vertices = points
                    .iter()
                    .enumerate()
                    .map(|(i, p)| resolve_point(&format!("fence.polygon[{i}]"), p, origin))
                    .collect::<Result<Vec<_>, _>>()?;
                if signed_area(&vertices).abs() < 1e-6 {
                    return Err("fence.polygon: encloses no area".to_string());
                }
                Shape::Polygon(vertices)
            }
            (Some(_), Some(_)) => {
                return Err("fence: give a circle or a polygon, not both".to_string())
            }
            (None, None) => return Err("fence: needs a circle or a polygon".to_string()),
        };
        Ok(Fence {
            shape,
            action: self.action,
        })
    }
}

fn signed_area(vertices: &[[f64; 2]]) -> f64 {
    let n = vertices.len();
    (0..n)
        .map(|i| {
            let (a, b) = (vertices[i], vertices[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        / 2.0
}

impl Fence {
    /// The enclosed area (m²).
    pub fn area_m2(&self) -> f64 {
        match &self.shape {
            Shape::Circle { radius_m, .. } => std::f64::consts::PI * radius_m * radius_m,
            Shape::Polygon(vertices) => signed_area(vertices).abs(),
        }
    }

    /// Whether (north, east) is inside (or on the boundary).
    pub fn contains(&self, point: [f64; 2]) -> bool {
        match &self.shape {
            Shape::Circle { center, radius_m } => {
                (point[0] - center[0]).hypot(point[1] - center[1]) <= *radius_m
            }
            Shape::Polygon(vertices) => {
                // Even-odd rule: count the edges a ray towards +east crosses.
                let mut inside = false;
                let n = vertices.len();
                for i in 0..n {
                    let (a, b) = (vertices[i], vertices[(i + n - 1) % n]);
                    if (a[0] > point[0]) != (b[0] > point[0]) {
                        let east_at = a[1] + (point[0] - a[0]) * (b[1] - a[1]) / (b[0] - a[0]);
                        if point[1] < east_at {
                            inside = !inside;
                        }
                    }
                }
                inside
            }
        }
    }
}

/// A change of the fence's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FenceEvent {
    Breached {
        position: [f64; 2],
        action: FenceAction,
    },
    Back {
        position: [f64; 2],
    },
}

impl std::fmt::Display for FenceEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FenceEvent::Breached { position, action } => write!(
                f,
                "fence breached at N {:.1} E {:.1} m: {}",
                position[0],
                position[1],
                match action {
                    FenceAction::Report => "reporting only",
                    FenceAction::Hold => "holding",
                    FenceAction::Disarm => "disarming",
                }
            ),
            FenceEvent::Back { position } => write!(
                f,
                "back inside the fence at N {:.1} E {:.1} m",
                position[0], position[1]
            ),
        }
    }
}

/// The fence and whether the vehicle is outside it.
#[derive(Debug, Clone)]
pub struct FenceMonitor {
    pub fence: Fence,
    breached: bool,
}

impl FenceMonitor {
    pub fn new(fence: Fence) -> Self {
        FenceMonitor {
            fence,
            breached: false,
        }
    }

    pub fn is_breached(&self) -> bool {
        self.breached
    }

    /// The vehicle at `position` (north, east).
    pub fn check(&mut self, position: [f64; 2]) -> Option<FenceEvent> {
        let inside = self.fence.contains(position);
        match (self.breached, inside) {
            (false, false) => {
                self.breached = true;
                Some(FenceEvent::Breached {
                    position,
                    action: self.fence.action,
                })
            }
            (true, true) => {
                self.breached = false;
                Some(FenceEvent::Back { position })
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn load(text: &str) -> Result<FenceConfig, toml::de::Error> {
        toml::from_str(text)
    }

    #[test]
    fn circles_and_polygons_local_or_global() {
        let circle =
            load("circle = { center = { north_m = 10.0, east_m = 0.0 }, radius_m = 5.0 }\n")
                .unwrap()
                .resolve(None)
                .unwrap();
        assert_eq!(circle.action, FenceAction::Hold);
        assert!(circle.contains([10.0, 4.9]) && circle.contains([15.0, 0.0]));
        assert!(!circle.contains([10.0, 5.1]));

        // An L-shaped polygon: the notch is outside.
        let polygon = load(
            "action = \"disarm\"\npolygon = [\n\
             { north_m = 0.0, east_m = 0.0 }, { north_m = 0.0, east_m = 10.0 },\n\
             { north_m = 5.0, east_m = 10.0 }, { north_m = 5.0, east_m = 5.0 },\n\
             { north_m = 10.0, east_m = 5.0 }, { north_m = 10.0, east_m = 0.0 }]\n",
        )
        .unwrap()
        .resolve(None)
        .unwrap();
        assert_eq!(polygon.action, FenceAction::Disarm);
        assert!(polygon.contains([2.0, 8.0]) && polygon.contains([8.0, 2.0]));
        assert!(!polygon.contains([8.0, 8.0]) && !polygon.contains([-1.0, 1.0]));

        let origin = GeoOrigin {
            latitude_deg: 47.0,
            longitude_deg: 8.0,
        };
        let global = load(
            "action = \"report\"\n\
             circle = { center = { latitude_deg = 47.001, longitude_deg = 8.0 }, radius_m = 50.0 }\n",
        )
        .unwrap();
        let fence = global.resolve(Some(&origin)).unwrap();
        // 0.001 degree of latitude is about 111 m north.
        assert!(fence.contains([111.3, 0.0]) && !fence.contains([0.0, 0.0]));
        let error = global.resolve(None).unwrap_err();
        assert!(
            error.contains("fence.circle.center") && error.contains("[gcs.origin]"),
            "{error}"
        );
    }

    #[test]
    fn bad_fences_name_the_key() {
        for (text, needle) in [
            (
                "circle = { center = { north_m = 0.0, east_m = 0.0 }, radius_m = -1.0 }",
                "fence.circle.radius_m = -1",
            ),
            (
                "polygon = [{ north_m = 0.0, east_m = 0.0 }, { north_m = 1.0, east_m = 0.0 }]",
                "fence.polygon: 2 vertices",
            ),
            (
                "polygon = [{ north_m = 0.0, east_m = 0.0 }, { north_m = 1.0, east_m = 0.0 }, { north_m = 2.0, east_m = 0.0 }]",
                "encloses no area",
            ),
            ("action = \"hold\"", "needs a circle or a polygon"),
        ] {
            let error = load(text).unwrap().resolve(None).unwrap_err();
            assert!(error.contains(needle), "{text}: {error}");
        }
        assert!(load("radius = 3.0").is_err());
    }

    #[test]
    fn a_breach_trips_once_and_clears_inside() {
        let mut monitor = FenceMonitor::new(
            load("circle = { center = { north_m = 0.0, east_m = 0.0 }, radius_m = 10.0 }")
                .unwrap()
                .resolve(None)
                .unwrap(),
        );
        assert_eq!(monitor.check([0.0, 9.0]), None);
        let event = monitor.check([0.0, 11.0]).unwrap();
        assert_eq!(
            event.to_string(),
            "fence breached at N 0.0 E 11.0 m: holding"
        );
        assert!(monitor.is_breached());
        assert_eq!(monitor.check([0.0, 12.0]), None);
        assert!(matches!(
            monitor.check([0.0, 1.0]),
            Some(FenceEvent::Back { .. })
        ));
        assert!(matches!(
            monitor.check([20.0, 0.0]),
            Some(FenceEvent::Breached { .. })
        ));
    }
}
