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

/// Largest map side accepted.
const MAX_SIZE: f32 = 1.0e4;
/// Largest episode limit accepted.
const MAX_LIMIT: usize = 1_000_000;
/// Most units on a map (both sides).
const MAX_UNITS: usize = 4096;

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
            crate::files::read_text(path).map_err(|e| EnvError::config("map_file", path.display(), e.to_string()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks a map's TOML; syntax and schema errors name the line and column.
    pub fn parse(text: &str, source: &str) -> Result<Self, EnvError> {
        let m: MapSpec = toml::from_str(text).map_err(|e| {
            let at = e.span().map(|sp| {
                let before = &text[..sp.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let column = before.len() - before.rfind('\n').map_or(0, |k| k + 1) + 1;
                format!("{source}:{line}:{column}")
            });
            EnvError::config(
                "map_file",
                at.unwrap_or_else(|| source.to_string()),
                e.message().trim().replace('\n', " "),
            )
        })?;
        m.validate(source)?;
        Ok(m)
    }

    fn validate(&self, source: &str) -> Result<(), EnvError> {
        let bad = |what: String| Err(EnvError::config("map_file", source, what));
        for (field, v) in [
            ("size", &self.size[..]),
            ("walkable", &self.walkable[..]),
            ("ally_spawn", &self.ally_spawn[..]),
            ("enemy_spawn", &self.enemy_spawn[..]),
            ("attack_point", &self.attack_point[..]),
        ] {
            if v.iter().any(|x| !x.is_finite()) {
                return bad(format!("{field} {v:?} must be finite numbers"));
            }
        }
        let [w, h] = self.size;
        if !(w > 0.0 && h > 0.0 && w <= MAX_SIZE && h <= MAX_SIZE) {
            return bad(format!("size {:?} must be positive and at most {MAX_SIZE}", self.size));
        }
        let [ax, ay] = self.attack_point;
        if !(0.0..=w).contains(&ax) || !(0.0..=h).contains(&ay) {
            return bad(format!("attack_point {:?} must lie inside the map", self.attack_point));
        }
        if self.limit > MAX_LIMIT {
            return bad(format!("limit {} must be at most {MAX_LIMIT}", self.limit));
        }
        let units = self.allies.iter().chain(&self.enemies).map(|g| g.count).fold(0usize, |a, c| a.saturating_add(c));
        if units > MAX_UNITS {
            return bad(format!("{units} units: at most {MAX_UNITS} per map"));
        }
        let [x0, y0, x1, y1] = self.walkable;
        if !(0.0 <= x0 && x0 < x1 && x1 <= w && 0.0 <= y0 && y0 < y1 && y1 <= h) {
            return bad(format!("walkable {:?} must be a rectangle inside the map", self.walkable));
        }
        if self.limit == 0 {
            return bad("limit must be at least 1".into());
        }
        // Every unit must fit where it moves (the walkable area, or the whole map if it flies).
        for g in self.allies.iter().chain(&self.enemies).filter(|g| g.count > 0) {
            let st = g.unit.stats();
            let (span_w, span_h) = if st.air { (w, h) } else { (x1 - x0, y1 - y0) };
            if 2.0 * st.radius > span_w.min(span_h) {
                return bad(format!(
                    "a {} (radius {}) does not fit in the {} {:.2} x {:.2}",
                    g.unit.name(),
                    st.radius,
                    if st.air { "map" } else { "walkable area" },
                    span_w,
                    span_h
                ));
            }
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

    /// Allied (or enemy) unit types and positions before jitter, in agent (unit) order.
    ///
    /// The layout is SMAClite's `__place_group`: the side's units in group order fill a square
    /// grid of ceil(sqrt(n)) columns row by row, each unit packed against the previous one by
    /// their radii plus a 0.05 gap, each row as tall as its largest unit, the block centred on
    /// the spawn point by its widest row and its total height; the enemy's block is the same
    /// turned by 180 degrees. The allies are then numbered as SMAC numbers its agents: sorted by
    /// unit type (the order of `ally_types`), then x, then y (`init_units`); the enemies keep
    /// the group order.
    pub fn formation(&self, allies: bool) -> Vec<(UnitType, [f32; 2])> {
        let groups = if allies { &self.allies } else { &self.enemies };
        let units: Vec<UnitType> = groups.iter().flat_map(|g| std::iter::repeat_n(g.unit, g.count)).collect();
        let n = units.len();
        if n == 0 {
            return Vec::new();
        }
        let side = (n as f32).sqrt().ceil() as usize;
        let rows: Vec<&[UnitType]> = units.chunks(side).collect();
        let radius = |u: &UnitType| u.stats().radius;
        let row_radii: Vec<f32> = rows.iter().map(|r| r.iter().map(radius).fold(0.0, f32::max)).collect();
        // SMAClite counts all `side` rows in the height, empty ones included (radius 0).
        let height = 2.0 * row_radii.iter().sum::<f32>() + (side as f32 - 1.0) * GROUP_BUFFER;
        let width = rows.iter().map(|r| r.iter().map(|u| 2.0 * radius(u)).sum::<f32>()).fold(0.0, f32::max);
        let centre = if allies { self.ally_spawn } else { self.enemy_spawn };
        let m = if allies { 1.0 } else { -1.0 };
        let x0 = centre[0] - m * width / 2.0;
        let mut y = centre[1] - m * height / 2.0;
        let mut prev_row = 0.0;
        let mut placed = Vec::with_capacity(n);
        for (row, &rr) in rows.iter().zip(&row_radii) {
            let mut x = x0;
            y += m * (prev_row + rr);
            prev_row = rr;
            let mut prev_unit = 0.0;
            for u in row.iter() {
                let r = radius(u);
                x += m * (prev_unit + r);
                prev_unit = r;
                placed.push((*u, [x, y]));
                x += m * GROUP_BUFFER;
            }
            y += m * GROUP_BUFFER;
        }
        if allies {
            let rank = |t: UnitType| self.ally_types.iter().position(|&a| a == t).unwrap_or(self.ally_types.len());
            placed.sort_by(|(ta, pa), (tb, pb)| {
                (rank(*ta), pa[0], pa[1]).partial_cmp(&(rank(*tb), pb[0], pb[1])).expect("finite spawn positions")
            });
        }
        placed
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

    /// SMAC's reward normaliser: `reward_death` per enemy + `reward_win` + the enemies' hp and
    /// shields (`max_reward` in SMAC's `__init__` and `init_units`).
    pub fn max_reward(&self, reward_death: f32, reward_win: f32) -> f32 {
        let pool: f32 = self.enemies.iter().map(|g| g.count as f32 * (g.unit.stats().hp + g.unit.stats().shield)).sum();
        reward_death * self.n_enemies() as f32 + reward_win + pool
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
            assert_eq!(MapSpec::built_in(name).unwrap().max_reward(10.0, 200.0), want, "{name}");
        }
        // The kill and win rewards scale it (SMAC), so a changed value still tops out at 20.
        assert_eq!(MapSpec::built_in("3m").unwrap().max_reward(5.0, 100.0), 3.0 * 5.0 + 100.0 + 135.0);
    }

    #[test]
    fn mmm_layout_is_smaclites_and_agents_are_numbered_as_in_smac() {
        let m = MapSpec::built_in("MMM").unwrap();
        let f = m.formation(true);
        let close = |p: [f32; 2], q: [f32; 2]| (p[0] - q[0]).abs() < 1e-4 && (p[1] - q[1]).abs() < 1e-4;
        // SMAC's agent order: marauders, marines, medivac (by type id), each by x then y.
        let types: Vec<&str> = f.iter().map(|(t, _)| t.name()).collect();
        assert_eq!(types, [&["marauder"; 2][..], &["marine"; 7][..], &["medivac"][..]].concat());
        // SMAClite's `__place_group` for {medivac: 1, marine: 7, marauder: 2} at (9, 16), worked
        // by hand: width 3.75 (the first row), height 2 * 1.6875 + 3 * 0.05.
        assert!(close(f[9].1, [7.875, 14.9875]), "medivac {:?}", f[9].1);
        assert!(close(f[0].1, [7.6875, 17.15]), "marauder {:?}", f[0].1);
        assert!(close(f[1].1, [8.8625, 17.15]), "marauder {:?}", f[1].1);
        assert!(close(f[2].1, [7.5, 16.1625]), "first marine {:?}", f[2].1);
        assert!(close(f[8].1, [10.65, 14.9875]), "last marine {:?}", f[8].1);
        // The enemy block is the same turned about its spawn point, in group order.
        let e = m.formation(false);
        assert_eq!(e[0].0, UnitType::Medivac);
        assert!(close(e[0].1, [23.0 + 9.0 - 7.875, 16.0 + 16.0 - 14.9875]), "enemy medivac {:?}", e[0].1);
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
        // Syntax and type errors carry the line and column.
        let line = ok.lines().position(|l| l.starts_with("limit = ")).unwrap() + 1;
        let err = MapSpec::parse(&ok.replace("limit = 60", "limit = \"sixty\""), "w.toml").unwrap_err().to_string();
        assert!(err.contains(&format!("w.toml:{line}:")), "{err}");
        // Non-finite numbers, an attack point off the map, a unit too big for the map.
        let err = MapSpec::parse(&ok.replace("attack_point = [9.0, 16.0]", "attack_point = [nan, 16.0]"), "n.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("attack_point") && err.contains("finite"), "{err}");
        let err = MapSpec::parse(&ok.replace("attack_point = [9.0, 16.0]", "attack_point = [99.0, 16.0]"), "o.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("attack_point") && err.contains("inside"), "{err}");
        let tiny = ok
            .replace("size = [32.0, 32.0]", "size = [1.0, 1.0]")
            .replace("walkable = [0.0, 8.0, 32.0, 24.0]", "walkable = [0.0, 0.0, 1.0, 0.5]")
            .replace("attack_point = [9.0, 16.0]", "attack_point = [0.5, 0.25]");
        let err = MapSpec::parse(&tiny, "t.toml").unwrap_err().to_string();
        assert!(err.contains("does not fit"), "{err}");
    }
}
