//! Maps as data: one TOML file per map (`crates/srsv-envs/maps/*.toml` are built in; any file
//! with the same fields can be given as `map_file`), so a map is added without touching the
//! engine.

use serde::{Deserialize, Serialize};

use super::units::UnitType;
use crate::error::EnvError;

/// A group of identical units.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Group {
    /// Unit type.
    #[serde(rename = "type")]
    pub unit: UnitType,
    /// How many.
    pub count: usize,
}

/// A map.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapSpec {
    /// Name.
    pub name: String,
    /// Width and height.
    pub size: [f32; 2],
    /// Walkable rectangle for ground units `[x0, y0, x1, y1]` (SMAC's corridor is y in [8, 24)).
    pub walkable: [f32; 4],
    /// Episode limit in env steps.
    pub limit: usize,
    /// Centre of the allied formation.
    pub ally_spawn: [f32; 2],
    /// Centre of the enemy formation.
    pub enemy_spawn: [f32; 2],
    /// Where the enemy attack-moves to.
    pub attack_point: [f32; 2],
    /// Type order of the allies' one-hot (empty: no type bits).
    #[serde(default)]
    pub ally_types: Vec<UnitType>,
    /// Type order of the enemies' one-hot (empty: no type bits).
    #[serde(default)]
    pub enemy_types: Vec<UnitType>,
    /// Allied groups, in agent order.
    pub allies: Vec<Group>,
    /// Enemy groups.
    pub enemies: Vec<Group>,
}

const BUILT_IN: &[(&str, &str)] = &[
    ("3m", include_str!("../../maps/3m.toml")),
    ("8m", include_str!("../../maps/8m.toml")),
    ("2s3z", include_str!("../../maps/2s3z.toml")),
    ("3s5z", include_str!("../../maps/3s5z.toml")),
    ("MMM", include_str!("../../maps/MMM.toml")),
    ("MMM2", include_str!("../../maps/MMM2.toml")),
    ("8m_vs_9m", include_str!("../../maps/8m_vs_9m.toml")),
    ("10m_vs_11m", include_str!("../../maps/10m_vs_11m.toml")),
    ("5m_vs_6m", include_str!("../../maps/5m_vs_6m.toml")),
    ("3s_vs_5z", include_str!("../../maps/3s_vs_5z.toml")),
    ("27m_vs_30m", include_str!("../../maps/27m_vs_30m.toml")),
];

/// Names of the built-in maps.
pub fn built_in_names() -> Vec<&'static str> {
    BUILT_IN.iter().map(|(n, _)| *n).collect()
}

/// Gap between units of a formation.
const GROUP_BUFFER: f32 = 0.05;

impl MapSpec {
    /// A built-in map by name.
    pub fn built_in(name: &str) -> Result<Self, EnvError> {
        let (_, text) = BUILT_IN.iter().find(|(n, _)| *n == name).ok_or_else(|| {
            EnvError::config("map", name, format!("unknown map (built in: {})", built_in_names().join(", ")))
        })?;
        Self::parse(text, name)
    }

    /// Reads a map file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, EnvError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| EnvError::config("map_file", path.display(), e.to_string()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks a map's TOML.
    pub fn parse(text: &str, source: &str) -> Result<Self, EnvError> {
        let m: MapSpec = toml::from_str(text)
            .map_err(|e| EnvError::config("map_file", source, e.message().trim().replace('\n', " ")))?;
        m.validate(source)?;
        Ok(m)
    }

    fn validate(&self, source: &str) -> Result<(), EnvError> {
        let bad = |what: String| Err(EnvError::config("map_file", source, what));
        let [w, h] = self.size;
        if !(w > 0.0 && h > 0.0) {
            return bad(format!("size {:?} must be positive", self.size));
        }
        let [x0, y0, x1, y1] = self.walkable;
        if !(0.0 <= x0 && x0 < x1 && x1 <= w && 0.0 <= y0 && y0 < y1 && y1 <= h) {
            return bad(format!("walkable {:?} must be a rectangle inside the map", self.walkable));
        }
        if self.limit == 0 {
            return bad("limit must be at least 1".into());
        }
        if self.allies.iter().map(|g| g.count).sum::<usize>() == 0
            || self.enemies.iter().map(|g| g.count).sum::<usize>() == 0
        {
            return bad("both sides need at least one unit".into());
        }
        for (side, groups, types) in
            [("ally", &self.allies, &self.ally_types), ("enemy", &self.enemies, &self.enemy_types)]
        {
            if !types.is_empty()
                && let Some(g) = groups.iter().find(|g| !types.contains(&g.unit))
            {
                return bad(format!("{side} {} is missing from {side}_types {types:?}", g.unit.name()));
            }
        }
        // Every spawned unit must stand on walkable ground (or inside the map, if it flies).
        for (side, pos) in [("ally", self.formation(true)), ("enemy", self.formation(false))] {
            for (k, (ty, p)) in pos.iter().enumerate() {
                let r = ty.stats().radius;
                let inside = if ty.stats().air {
                    p[0] >= 0.0 && p[0] <= w && p[1] >= 0.0 && p[1] <= h
                } else {
                    p[0] - r >= x0 && p[0] + r <= x1 && p[1] - r >= y0 && p[1] + r <= y1
                };
                if !inside {
                    return bad(format!(
                        "{side} unit {k} ({}) spawns at ({:.2}, {:.2}), outside the walkable area",
                        ty.name(),
                        p[0],
                        p[1]
                    ));
                }
            }
        }
        Ok(())
    }

    /// Allied (or enemy) unit types and positions before jitter: a square grid of
    /// ceil(sqrt(n)) columns centred on the spawn point (the enemy's mirrored), in group order.
    pub fn formation(&self, allies: bool) -> Vec<(UnitType, [f32; 2])> {
        let groups = if allies { &self.allies } else { &self.enemies };
        let units: Vec<UnitType> = groups.iter().flat_map(|g| std::iter::repeat_n(g.unit, g.count)).collect();
        let n = units.len();
        if n == 0 {
            return Vec::new();
        }
        let cols = (n as f32).sqrt().ceil() as usize;
        let rows = n.div_ceil(cols);
        let cell = units.iter().map(|u| 2.0 * u.stats().radius).fold(0.0f32, f32::max) + GROUP_BUFFER;
        let centre = if allies { self.ally_spawn } else { self.enemy_spawn };
        let sign = if allies { 1.0 } else { -1.0 };
        units
            .into_iter()
            .enumerate()
            .map(|(k, u)| {
                let (c, r) = ((k % cols) as f32, (k / cols) as f32);
                let dx = (c - (cols as f32 - 1.0) / 2.0) * cell;
                let dy = (r - (rows as f32 - 1.0) / 2.0) * cell;
                (u, [centre[0] + sign * dx, centre[1] + sign * dy])
            })
            .collect()
    }

    /// Number of allied units (agents).
    pub fn n_allies(&self) -> usize {
        self.allies.iter().map(|g| g.count).sum()
    }

    /// Number of enemy units.
    pub fn n_enemies(&self) -> usize {
        self.enemies.iter().map(|g| g.count).sum()
    }

    /// Do the allies (enemies) have shields in observations (Protoss units)?
    pub fn shields(&self, allies: bool) -> bool {
        let groups = if allies { &self.allies } else { &self.enemies };
        groups.iter().any(|g| g.unit.is_protoss())
    }

    /// SMAC's reward normaliser: 10 per enemy + 200 for the win + the enemies' hp and shields.
    pub fn max_reward(&self) -> f32 {
        let pool: f32 = self.enemies.iter().map(|g| g.count as f32 * (g.unit.stats().hp + g.unit.stats().shield)).sum();
        10.0 * self.n_enemies() as f32 + 200.0 + pool
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_built_in_map_loads() {
        for name in built_in_names() {
            let m = MapSpec::built_in(name).unwrap();
            assert_eq!(m.name, name);
        }
        assert!(MapSpec::built_in("4m").unwrap_err().to_string().contains("unknown map"));
    }

    #[test]
    fn max_reward_matches_smac() {
        for (name, want) in [
            ("3m", 365.0),
            ("2s3z", 1020.0),
            ("3s5z", 1510.0),
            ("MMM2", 1205.0),
            ("3s_vs_5z", 1000.0),
            ("27m_vs_30m", 1850.0),
        ] {
            assert_eq!(MapSpec::built_in(name).unwrap().max_reward(), want, "{name}");
        }
    }

    #[test]
    fn bad_map_files_are_refused() {
        let ok = include_str!("../../maps/3m.toml");
        let err = MapSpec::parse(&ok.replace("limit = 60\n", ""), "x.toml").unwrap_err().to_string();
        assert!(err.contains("x.toml") && err.contains("limit"), "{err}");
        let err = MapSpec::parse(&ok.replace("ally_spawn = [9.0, 16.0]", "ally_spawn = [9.0, 30.0]"), "y.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("outside the walkable area"), "{err}");
        let err = MapSpec::parse(&ok.replace("\"marine\"", "\"ultralisk\""), "z.toml").unwrap_err().to_string();
        assert!(err.contains("ultralisk"), "{err}");
    }
}
