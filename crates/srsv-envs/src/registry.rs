//! The `[env]` table of an experiment: which env, with which options.

use serde::de::{self, DeserializeSeed, IntoDeserializer, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};

use crate::dubins::{DubinsCar, DubinsConfig};
use crate::env::MultiAgentEnv;
use crate::error::EnvError;
use crate::mujoco::HalfCheetahConfig;
use crate::smac::{Smac, SmacConfig};

/// Names accepted by `name = "..."` in `[env]` and by `--env`.
pub const ENV_NAMES: &[&str] = &["dubins", "smac", "mujoco-halfcheetah"];

/// An env choice with its options, as written in `[env]` (`name` selects the variant and
/// defaults to `"dubins"`; write it first).
///
/// Deserialisation streams the options into the env's own config struct instead of buffering
/// them, so that TOML errors keep the line and column of the offending key.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "name", rename_all = "lowercase")]
pub enum EnvConfig {
    /// DubinsCar navigation.
    Dubins(DubinsConfig),
    /// SMAC-like combat.
    Smac(SmacConfig),
    /// Multi-agent MuJoCo HalfCheetah (real MuJoCo; the `mujoco` cargo feature).
    #[serde(rename = "mujoco-halfcheetah")]
    MujocoHalfcheetah(HalfCheetahConfig),
}

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig::Dubins(DubinsConfig::default())
    }
}

impl EnvConfig {
    /// The default options of env `name`.
    pub fn by_name(name: &str) -> Result<Self, EnvError> {
        match name {
            "dubins" => Ok(EnvConfig::Dubins(DubinsConfig::default())),
            "smac" => Ok(EnvConfig::Smac(SmacConfig::default())),
            "mujoco-halfcheetah" => Ok(EnvConfig::MujocoHalfcheetah(HalfCheetahConfig::default())),
            other => Err(EnvError::UnknownEnv(other.to_string(), ENV_NAMES.join(", "))),
        }
    }

    /// Env name.
    pub fn name(&self) -> &'static str {
        match self {
            EnvConfig::Dubins(_) => "dubins",
            EnvConfig::Smac(_) => "smac",
            EnvConfig::MujocoHalfcheetah(_) => "mujoco-halfcheetah",
        }
    }

    /// Env name with its map, for tables (`dubins`, `smac/3m`).
    pub fn label(&self) -> String {
        match self {
            EnvConfig::Dubins(_) => "dubins".into(),
            EnvConfig::MujocoHalfcheetah(c) => format!("mujoco-halfcheetah/{}", c.partition),
            EnvConfig::Smac(c) => match &c.map_file {
                Some(p) => format!("smac/{}", p.display()),
                None => format!("smac/{}", c.map),
            },
        }
    }

    /// Number of agents.
    pub fn agents(&self) -> Result<usize, EnvError> {
        match self {
            EnvConfig::Dubins(c) => Ok(c.agents),
            EnvConfig::Smac(c) => Ok(c.map_spec()?.n_allies()),
            EnvConfig::MujocoHalfcheetah(c) => Ok(c.partition()?.n_agents()),
        }
    }

    /// The same env with `n` agents (DubinsCar scales its area and obstacles with it; a SMAC
    /// map fixes its population).
    pub fn with_agents(&self, n: usize) -> Result<Self, EnvError> {
        match self {
            EnvConfig::Dubins(c) => Ok(EnvConfig::Dubins(c.clone().with_agents(n))),
            EnvConfig::Smac(c) => {
                let m = c.map_spec()?;
                if m.n_allies() == n {
                    Ok(self.clone())
                } else {
                    Err(EnvError::config(
                        "agents",
                        n,
                        format!("map {} has {} agents; pick another map", m.name, m.n_allies()),
                    ))
                }
            }
            EnvConfig::MujocoHalfcheetah(c) => {
                let have = c.partition()?.n_agents();
                if have == n {
                    Ok(self.clone())
                } else {
                    Err(EnvError::config("agents", n, format!("partition {} has {have} agents", c.partition)))
                }
            }
        }
    }

    /// Checks every option.
    pub fn validate(&self) -> Result<(), EnvError> {
        match self {
            EnvConfig::Dubins(c) => c.validate(),
            EnvConfig::Smac(c) => c.validate(),
            EnvConfig::MujocoHalfcheetah(c) => c.validate(),
        }
    }

    /// Builds one env instance.
    pub fn build(&self) -> Result<Box<dyn MultiAgentEnv>, EnvError> {
        match self {
            EnvConfig::Dubins(c) => Ok(Box::new(DubinsCar::new(c.clone())?)),
            EnvConfig::Smac(c) => Ok(Box::new(Smac::new(c.clone())?)),
            EnvConfig::MujocoHalfcheetah(c) => crate::mujoco::build(c),
        }
    }
}

impl<'de> Deserialize<'de> for EnvConfig {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_map(EnvVisitor)
    }
}

struct EnvVisitor;

impl<'de> Visitor<'de> for EnvVisitor {
    type Value = EnvConfig;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("an [env] table")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<EnvConfig, A::Error> {
        let first: Option<String> = map.next_key()?;
        let (name, pending) = match first.as_deref() {
            // Checked while the value is read, so the error carries the value's position.
            Some("name") => (map.next_value_seed(KnownName)?, None),
            _ => ("dubins".to_string(), first),
        };
        let fields = match name.as_str() {
            "smac" => struct_fields::<SmacConfig>(),
            "mujoco-halfcheetah" => struct_fields::<HalfCheetahConfig>(),
            _ => struct_fields::<DubinsConfig>(),
        };
        let defaulted = pending.is_some();
        let rest = RestOfTable { map, pending, name: name.clone(), fields, defaulted };
        let access = de::value::MapAccessDeserializer::new(rest);
        match name.as_str() {
            "dubins" => Ok(EnvConfig::Dubins(DubinsConfig::deserialize(access)?)),
            "smac" => Ok(EnvConfig::Smac(SmacConfig::deserialize(access)?)),
            "mujoco-halfcheetah" => Ok(EnvConfig::MujocoHalfcheetah(HalfCheetahConfig::deserialize(access)?)),
            other => Err(de::Error::unknown_variant(other, ENV_NAMES)),
        }
    }
}

/// The remaining keys of `[env]` after `name`, forwarded without buffering.
struct RestOfTable<A> {
    map: A,
    pending: Option<String>,
    name: String,
    fields: &'static [&'static str],
    /// `name` was not the first key, so the env defaulted to dubins.
    defaulted: bool,
}

impl<'de, A: MapAccess<'de>> MapAccess<'de> for RestOfTable<A> {
    type Error = A::Error;

    fn next_key_seed<K: DeserializeSeed<'de>>(&mut self, seed: K) -> Result<Option<K::Value>, A::Error> {
        loop {
            let key = match self.pending.take() {
                Some(k) => k,
                None => match self.map.next_key::<String>()? {
                    Some(k) => k,
                    None => return Ok(None),
                },
            };
            if key == "name" {
                let v: String = self.map.next_value()?;
                if v != self.name {
                    return Err(de::Error::custom(format!(
                        "`name = \"{v}\"` must be the first key of [env] (options were read as `{}`)",
                        self.name
                    )));
                }
                continue;
            }
            if !self.fields.contains(&key.as_str()) {
                // Raise it while reading the value: the error then points at the key's line.
                let hint = if self.defaulted {
                    " (for another env, write `name = \"...\"` as the first key of [env])"
                } else {
                    ""
                };
                let msg = format!("unknown field `{key}`, expected one of {}{hint}", quoted(self.fields));
                return Err(self
                    .map
                    .next_value_seed(Reject(msg))
                    .err()
                    .unwrap_or_else(|| de::Error::custom("unreachable")));
            }
            return seed.deserialize(key.into_deserializer()).map(Some);
        }
    }

    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, A::Error> {
        self.map.next_value_seed(seed)
    }
}

fn quoted(names: &[&str]) -> String {
    names.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ")
}

/// Reads the env name, refusing unknown ones.
struct KnownName;

impl<'de> DeserializeSeed<'de> for KnownName {
    type Value = String;

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<String, D::Error> {
        let name = String::deserialize(d)?;
        if ENV_NAMES.contains(&name.as_str()) {
            Ok(name)
        } else {
            Err(de::Error::custom(format!("unknown env `{name}`, expected one of {}", quoted(ENV_NAMES))))
        }
    }
}

/// A value seed that fails with a fixed message.
struct Reject(String);

impl<'de> DeserializeSeed<'de> for Reject {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        de::IgnoredAny::deserialize(d)?;
        Err(de::Error::custom(self.0))
    }
}

/// The field names a derived `Deserialize` struct accepts.
pub fn struct_fields<T: for<'de> Deserialize<'de>>() -> &'static [&'static str] {
    struct Grab(std::cell::Cell<&'static [&'static str]>);
    #[derive(Debug)]
    struct Stop;
    impl std::fmt::Display for Stop {
        fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("stop")
        }
    }
    impl std::error::Error for Stop {}
    impl de::Error for Stop {
        fn custom<M: std::fmt::Display>(_: M) -> Self {
            Stop
        }
    }
    impl<'de> Deserializer<'de> for &Grab {
        type Error = Stop;
        fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Stop> {
            Err(Stop)
        }
        fn deserialize_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            fields: &'static [&'static str],
            _: V,
        ) -> Result<V::Value, Stop> {
            self.0.set(fields);
            Err(Stop)
        }
        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
            option unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier ignored_any
        }
    }
    let g = Grab(std::cell::Cell::new(&[]));
    let _ = T::deserialize(&g);
    g.0.get()
}
