//! Multi-agent HalfCheetah: the joint partitions, the k-hop observation tables and the action
//! mapping of the two observation variants (MA-MuJoCo / Gymnasium-Robotics, and MAT's).
//!
//! qpos / qvel indices: 0 rootx, 1 rootz, 2 rooty, 3 bthigh, 4 bshin, 5 bfoot, 6 fthigh,
//! 7 fshin, 8 ffoot; actuator `a` drives joint `a + 3`. The joint graph is the chain
//! bfoot - bshin - bthigh - fthigh - fshin - ffoot; each k-level list is sorted by label.

use serde::{Deserialize, Serialize};

use crate::error::EnvError;

/// Which observation (and action mapping) convention.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ObsVariant {
    /// MA-MuJoCo as Gymnasium-Robotics fixed it: agents in actuator order, k-hop local
    /// observations, the root's globals `[p1, p2, v0, v1, v2]`, zero padding to the longest
    /// agent, actions mapped to each agent's own actuators.
    #[default]
    #[serde(rename = "mamujoco")]
    MaMujoco,
    /// MAT's wrapper, to compare with MAT's published curves: agents in label order, globals
    /// `[p2, p1, v0, v2, v1]`, a one-hot agent id, each vector standardised over its own
    /// entries, and its action quirk: in 6x1 agent i drives actuator i whatever joint it
    /// observes (agent 0 sees bfoot but drives bthigh).
    Mat,
}

/// Joint names by qpos index 3..9.
pub const JOINTS: [&str; 6] = ["bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot"];

fn qidx(name: &str) -> usize {
    3 + JOINTS.iter().position(|&j| j == name).expect("known joint")
}

/// Neighbours of a joint in the chain.
fn neighbours(name: &str) -> Vec<&'static str> {
    const CHAIN: [&str; 6] = ["bfoot", "bshin", "bthigh", "fthigh", "fshin", "ffoot"];
    let k = CHAIN.iter().position(|&j| j == name).expect("known joint");
    let mut v = Vec::new();
    if k > 0 {
        v.push(CHAIN[k - 1]);
    }
    if k + 1 < CHAIN.len() {
        v.push(CHAIN[k + 1]);
    }
    v
}

/// One observation entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Entry {
    /// `qpos[i]`.
    Pos(usize),
    /// `qvel[i]`.
    Vel(usize),
}

/// The per-agent layout of a partition.
#[derive(Clone, Debug, PartialEq)]
pub struct Partition {
    /// Each agent's observation entries (local then global), before padding.
    pub obs: Vec<Vec<Entry>>,
    /// Each agent's actuators.
    pub actuators: Vec<Vec<usize>>,
    /// Observation width after padding (without an agent id).
    pub width: usize,
    /// Append a one-hot id and standardise (MAT).
    pub mat: bool,
}

impl Partition {
    /// The layout of `conf` ("2x3" or "6x1") with `k`-hop observations.
    pub fn new(conf: &str, k: usize, variant: ObsVariant) -> Result<Self, EnvError> {
        if k > 1 {
            return Err(EnvError::config("agent_obsk", k, "HalfCheetah supports 0 or 1"));
        }
        // Agents as lists of joints, in the variant's agent order.
        let agents: Vec<Vec<&str>> = match (conf, variant) {
            ("2x3", _) => vec![vec!["bthigh", "bshin", "bfoot"], vec!["fthigh", "fshin", "ffoot"]],
            ("6x1", ObsVariant::MaMujoco) => JOINTS.iter().map(|&j| vec![j]).collect(),
            ("6x1", ObsVariant::Mat) => {
                ["bfoot", "bshin", "bthigh", "ffoot", "fshin", "fthigh"].iter().map(|&j| vec![j]).collect()
            }
            (other, _) => return Err(EnvError::config("partition", other, "expected \"2x3\" or \"6x1\"")),
        };
        let globals: Vec<Entry> = match variant {
            ObsVariant::MaMujoco => vec![Entry::Pos(1), Entry::Pos(2), Entry::Vel(0), Entry::Vel(1), Entry::Vel(2)],
            ObsVariant::Mat => vec![Entry::Pos(2), Entry::Pos(1), Entry::Vel(0), Entry::Vel(2), Entry::Vel(1)],
        };
        let mut obs = Vec::new();
        for joints in &agents {
            let mut own: Vec<&str> = joints.clone();
            own.sort();
            // k = 0: qpos and qvel of the agent's own joints.
            let mut e: Vec<Entry> = own.iter().flat_map(|j| [Entry::Pos(qidx(j)), Entry::Vel(qidx(j))]).collect();
            if k == 1 {
                // k = 1: qpos of the joints one edge away, not already the agent's own.
                let mut near: Vec<&str> = own.iter().flat_map(|j| neighbours(j)).filter(|n| !own.contains(n)).collect();
                near.sort();
                near.dedup();
                e.extend(near.iter().map(|j| Entry::Pos(qidx(j))));
            }
            e.extend(globals.iter().copied());
            obs.push(e);
        }
        let width = obs.iter().map(Vec::len).max().unwrap_or(0);
        let actuators = match variant {
            // MAT concatenates the agents' actions in agent order, ignoring which joints they see.
            ObsVariant::Mat => {
                let per = 6 / agents.len();
                (0..agents.len()).map(|a| (a * per..(a + 1) * per).collect()).collect()
            }
            ObsVariant::MaMujoco => agents.iter().map(|js| js.iter().map(|j| qidx(j) - 3).collect()).collect(),
        };
        Ok(Partition { obs, actuators, width, mat: variant == ObsVariant::Mat })
    }

    /// Agents.
    pub fn n_agents(&self) -> usize {
        self.obs.len()
    }

    /// Observation width including the MAT agent id.
    pub fn obs_dim(&self) -> usize {
        self.width + if self.mat { self.n_agents() } else { 0 }
    }

    /// Writes every agent's observation into `out` (`[n * obs_dim]`).
    pub fn observe(&self, qpos: &[f64], qvel: &[f64], out: &mut [f32]) {
        let d = self.obs_dim();
        let n = self.n_agents();
        for (i, entries) in self.obs.iter().enumerate() {
            let o = &mut out[i * d..(i + 1) * d];
            o.fill(0.0);
            for (slot, e) in o.iter_mut().zip(entries) {
                *slot = match *e {
                    Entry::Pos(k) => qpos[k] as f32,
                    Entry::Vel(k) => qvel[k] as f32,
                };
            }
            if self.mat {
                o[self.width + i] = 1.0;
                // MAT standardises each vector over its own entries (population std).
                let mean = o.iter().map(|&x| f64::from(x)).sum::<f64>() / d as f64;
                let var = o.iter().map(|&x| (f64::from(x) - mean).powi(2)).sum::<f64>() / d as f64;
                let inv = 1.0 / var.sqrt().max(1e-8);
                o.iter_mut().for_each(|x| *x = ((f64::from(*x) - mean) * inv) as f32);
            }
        }
        debug_assert_eq!(out.len(), n * d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(p: &Partition, i: usize) -> Vec<String> {
        p.obs[i]
            .iter()
            .map(|e| match e {
                Entry::Pos(k) => format!("p{k}"),
                Entry::Vel(k) => format!("v{k}"),
            })
            .collect()
    }

    #[test]
    fn tables_match_ma_mujoco() {
        let p = Partition::new("2x3", 0, ObsVariant::MaMujoco).unwrap();
        assert_eq!(labels(&p, 0), ["p5", "v5", "p4", "v4", "p3", "v3", "p1", "p2", "v0", "v1", "v2"]);
        assert_eq!(labels(&p, 1)[..6], ["p8", "v8", "p7", "v7", "p6", "v6"]);
        let p = Partition::new("2x3", 1, ObsVariant::MaMujoco).unwrap();
        assert_eq!(labels(&p, 0)[6], "p6");
        assert_eq!(labels(&p, 1)[6], "p3");
        let p = Partition::new("6x1", 1, ObsVariant::Mat).unwrap();
        // MAT order: bfoot, bshin, bthigh, ffoot, fshin, fthigh.
        let k1: Vec<Vec<String>> = (0..6).map(|i| labels(&p, i)[2..labels(&p, i).len() - 5].to_vec()).collect();
        assert_eq!(
            k1,
            vec![vec!["p4"], vec!["p5", "p3"], vec!["p4", "p6"], vec!["p7"], vec!["p8", "p6"], vec!["p3", "p7"]]
        );
        assert_eq!(p.width, 9, "padded to the longest agent");
        assert_eq!(p.actuators[0], vec![0], "MAT's quirk: agent 0 sees bfoot, drives bthigh");
        let g = Partition::new("6x1", 0, ObsVariant::MaMujoco).unwrap();
        assert_eq!(g.actuators[2], vec![2]);
        assert_eq!(labels(&g, 2)[..2], ["p5", "v5"], "agent 2 = bfoot, in actuator order");
    }

    #[test]
    fn obs_sizes_per_partition_and_k() {
        for (conf, k, v, want) in [
            ("2x3", 0, ObsVariant::MaMujoco, 11),
            ("2x3", 1, ObsVariant::MaMujoco, 12),
            ("6x1", 0, ObsVariant::MaMujoco, 7),
            ("6x1", 1, ObsVariant::MaMujoco, 9),
            ("2x3", 0, ObsVariant::Mat, 11 + 2),
            ("2x3", 1, ObsVariant::Mat, 12 + 2),
            ("6x1", 0, ObsVariant::Mat, 7 + 6),
            ("6x1", 1, ObsVariant::Mat, 9 + 6),
        ] {
            assert_eq!(Partition::new(conf, k, v).unwrap().obs_dim(), want, "{conf} k={k} {v:?}");
        }
        assert!(Partition::new("3x2", 0, ObsVariant::Mat).is_err());
        assert!(Partition::new("6x1", 2, ObsVariant::Mat).is_err());
    }

    #[test]
    fn mat_vectors_are_standardised() {
        let p = Partition::new("6x1", 0, ObsVariant::Mat).unwrap();
        let qpos: Vec<f64> = (0..9).map(|k| k as f64 * 0.3).collect();
        let qvel: Vec<f64> = (0..9).map(|k| 1.0 - k as f64 * 0.2).collect();
        let mut out = vec![0.0; 6 * p.obs_dim()];
        p.observe(&qpos, &qvel, &mut out);
        for row in out.chunks(p.obs_dim()) {
            let m = row.iter().sum::<f32>() / row.len() as f32;
            let v = row.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / row.len() as f32;
            assert!(m.abs() < 1e-5 && (v - 1.0).abs() < 1e-4);
        }
    }
}
