//! The battle clock: how much game time a tick covers, and every time-based rate in the units
//! of that clock (`env.timing`).
//!
//! Unit stats ([`super::units`]) are Liquipedia "Legacy of the Void" figures in SC2's *Faster*
//! game speed (marine speed 3.15/s, cooldown 0.61 s): one Faster second is 22.4 game loops.
//! SC2's game-time mechanics are defined per *Normal* game second (16 loops): shields wait 10 s
//! and regenerate 2/s, energy regenerates 0.5625/s, a medivac heals 9 hp/s (the `_RL` units'
//! `UnitData.xml` in SMAC's maps, `../shared/research/smac_like.md` §1.3).
//!
//! - `"smac"` (default for new runs): SMAC steps SC2 `step_mul = 8` game loops per agent step,
//!   so a tick is one game loop, 1/22.4 Faster second (0.357 s per step). The Normal-second
//!   rates are converted to Faster seconds with the factor 22.4 / 16 = 1.4: shield delay
//!   10 / 1.4 = 7.143 s, shield regeneration 2 x 1.4 = 2.8/s, energy 0.5625 x 1.4 = 0.7875/s,
//!   heal 9 x 1.4 = 12.6 hp/s. Per tick (per loop) these are exactly SC2's: 160 loops of delay,
//!   0.125 shield, 0.0352 energy and 0.5625 hp per loop.
//! - `"smaclite"`: SMAClite's clock, 8 ticks of 1/16 s (0.5 s per step) with the Faster-speed
//!   stats, and its literal rates (10 s, 2/s, 0.5625/s, 9 hp/s; `smaclite/env/units/unit.py`).
//!   Per tick the game-time rates equal SC2's, but speeds, cooldowns and zerg regeneration run
//!   1.4x faster per tick than in SC2, so an episode limit covers 1.4x more fight.

use serde::{Deserialize, Serialize};

/// Game loops per Faster-speed second (SC2).
pub const LOOPS_PER_SECOND: f32 = 22.4;
/// Faster seconds per Normal game second (22.4 / 16).
pub const FASTER_PER_NORMAL: f32 = 1.4;

/// Which clock the battle runs on (`env.timing`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Timing {
    /// SMAC's: 8 game loops of 1/22.4 s per step, rates converted to Faster seconds.
    #[default]
    Smac,
    /// SMAClite's: 8 ticks of 1/16 s per step, SMAClite's rates.
    Smaclite,
}

impl Timing {
    /// Config spelling.
    pub fn name(&self) -> &'static str {
        match self {
            Timing::Smac => "smac",
            Timing::Smaclite => "smaclite",
        }
    }

    /// The clock's numbers.
    pub fn clock(&self) -> Clock {
        match self {
            Timing::Smac => Clock {
                dt: 1.0 / LOOPS_PER_SECOND,
                shield_delay: 10.0 / FASTER_PER_NORMAL,
                shield_regen: 2.0 * FASTER_PER_NORMAL,
                energy_regen: 0.5625 * FASTER_PER_NORMAL,
                heal_rate: 9.0 * FASTER_PER_NORMAL,
            },
            Timing::Smaclite => {
                Clock { dt: 1.0 / 16.0, shield_delay: 10.0, shield_regen: 2.0, energy_regen: 0.5625, heal_rate: 9.0 }
            }
        }
    }
}

/// Tick length and time-based rates, all in the same seconds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Clock {
    /// Seconds per tick.
    pub dt: f32,
    /// Seconds without damage before shields regenerate.
    pub shield_delay: f32,
    /// Shield points regenerated per second.
    pub shield_regen: f32,
    /// Energy regenerated per second.
    pub energy_regen: f32,
    /// Hit points a medivac heals per second.
    pub heal_rate: f32,
}

impl Default for Clock {
    fn default() -> Self {
        Timing::default().clock()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_clocks_agree_per_tick_on_game_time_rates() {
        // SC2's per-loop figures: 160 loops of shield delay, 2/16 shield, 0.5625/16 energy,
        // 9/16 hp healed per loop. Both clocks give them; only the Faster-speed stats differ.
        for t in [Timing::Smac, Timing::Smaclite] {
            let c = t.clock();
            assert!((c.shield_delay / c.dt - 160.0).abs() < 1e-3, "{t:?}");
            assert!((c.shield_regen * c.dt - 0.125).abs() < 1e-6, "{t:?}");
            assert!((c.energy_regen * c.dt - 0.5625 / 16.0).abs() < 1e-6, "{t:?}");
            assert!((c.heal_rate * c.dt - 9.0 / 16.0).abs() < 1e-6, "{t:?}");
        }
        // SMAC's step is 8 loops = 0.357 Faster seconds; SMAClite's is 0.5 s.
        assert!((8.0 * Timing::Smac.clock().dt - 0.357_142_85).abs() < 1e-6);
        assert_eq!(8.0 * Timing::Smaclite.clock().dt, 0.5);
    }
}
