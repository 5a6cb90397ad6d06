//! Behaviour of the SrSv network: causality, cached decode == full recompute, the appended-token
//! values against a slow reference, masking, population independence, gradient flow, files.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use srsv_model::infer::{ActionsOut, DecodeRequest, Decoded, Inference};
use srsv_model::net::PolicyOutputs;
use srsv_model::{ActionKind, Arch, HostActions, SrsvConfig, SrsvNet, Successors, TrainBatch, ValueMode, branch_len};

const OBS: usize = 6;

fn rngs(n: usize, seed: u64) -> Vec<Xoshiro256PlusPlus> {
    (0..n).map(|k| Xoshiro256PlusPlus::seed_from_u64(seed * 1000 + k as u64)).collect()
}

/// One sampled joint action with SrSv values per row (what a rollout decodes).
fn sample_with_values(inf: &Inference, rows: usize, n: usize, o: &[f32], seed: u64) -> Decoded {
    let req = DecodeRequest { rows, n, obs: o, available: None, greedy: false, values: true, keep_logits: false };
    inf.decode(&req, &mut rngs(rows, seed)).unwrap()
}

fn obs(rows: usize, n: usize, seed: u64) -> Vec<f32> {
    (0..rows * n * OBS).map(|k| ((k as f32 + 0.5) * 0.731 + seed as f32).sin() * 2.0).collect()
}

/// Every valid architecture x value mode, for a discrete and a continuous action space.
fn configs() -> Vec<SrsvConfig> {
    let mut v = vec![];
    for arch in Arch::ALL {
        for action in [ActionKind::Discrete { n: 4 }, ActionKind::Continuous { dim: 2 }] {
            for (mode, succ) in srsv_model::VALUE_MODES {
                if arch.check_value(mode).is_err() {
                    continue;
                }
                // Two blocks and two heads exercise the multi-block caches and head averaging.
                let cfg = SrsvConfig::new(OBS, action).with_value(mode).with_successors(succ).with_sizes(2, 16, 2);
                v.push(cfg.with_arch(arch));
            }
        }
    }
    v
}

/// A net whose weights are far from MAT's tiny init, so outputs react visibly to inputs.
fn net(cfg: &SrsvConfig, seed: u64) -> SrsvNet {
    // Noise from the test's own generator: Burn's global one is shared by the tests running
    // beside this one, so its draws would depend on their timing.
    struct Scale(Xoshiro256PlusPlus);
    impl burn::module::ModuleMapper for Scale {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let rng = &mut self.0;
            p.map(|t| {
                let dims = t.dims();
                let noise: Vec<f32> = (0..dims.iter().product::<usize>())
                    .map(|_| 0.4 * rand_distr::Distribution::<f32>::sample(&rand_distr::StandardNormal, rng))
                    .collect();
                let device = t.device();
                t + Tensor::<D>::from_data(burn::tensor::TensorData::new(noise, dims), &device)
            })
        }
    }
    let dev = Device::flex();
    SrsvNet::new(cfg, seed, &dev).unwrap().map(&mut Scale(Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x5ca1e)))
}

fn available(rows: usize, n: usize, na: usize) -> Vec<bool> {
    // Some actions unavailable, never all of an agent's.
    (0..rows * n * na).map(|k| (k * 7 + 3) % 5 != 0 || k % na == 0).collect()
}

/// Availability masks for a discrete config (none for continuous actions).
fn availability(cfg: &SrsvConfig, rows: usize, n: usize) -> Option<Vec<bool>> {
    match cfg.action {
        ActionKind::Discrete { n: na } => Some(available(rows, n, na)),
        _ => None,
    }
}

/// A sampled decode that also computes the values.
fn sampled_values<'a>(
    rows: usize,
    n: usize,
    obs: &'a [f32],
    available: Option<&'a [bool]>,
    keep_logits: bool,
) -> DecodeRequest<'a> {
    DecodeRequest { rows, n, obs, available, greedy: false, values: true, keep_logits }
}

fn host(a: &ActionsOut) -> HostActions<'_> {
    match a {
        ActionsOut::Discrete(x) => HostActions::Discrete(x),
        ActionsOut::Continuous(x) => HostActions::Continuous(x),
    }
}

fn vec3(t: Tensor<3>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn vec2(t: Tensor<2>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn cached_decode_equals_full_recompute() {
    for cfg in configs() {
        let net = net(&cfg, 1);
        let inf = Inference::new(&net);
        for n in [1usize, 2, 7, 33] {
            let rows = if n > 7 { 2 } else { 3 };
            let o = obs(rows, n, n as u64);
            let av = availability(&cfg, rows, n);
            let req = sampled_values(rows, n, &o, av.as_deref(), true);
            let dec = inf.decode(&req, &mut rngs(rows, 5)).unwrap();
            let batch = TrainBatch {
                rows,
                n,
                obs: &o,
                actions: host(&dec.actions),
                available: av.as_deref(),
                branch: dec.branch.as_ref().map(host),
            };
            let PolicyOutputs { logits, values } = net.forward_policy(&batch).unwrap();
            let dl = max_diff(&dec.logits, &vec3(logits));
            let dv = max_diff(&dec.values, &vec2(values));
            assert!(dl < 1e-4, "{:?}/{:?} n={n}: logits differ by {dl}", cfg.arch, cfg.value);
            assert!(dv < 1e-4, "{:?}/{:?}/{:?} n={n}: values differ by {dv}", cfg.arch, cfg.value, cfg.successors);
            // Log-probs of the sampled actions agree too.
            let lp = vec3(net.forward_train(&batch).unwrap().log_prob);
            let dlp = max_diff(&dec.log_prob, &lp);
            assert!(dlp < 1e-3, "{:?}/{:?} n={n}: log-probs differ by {dlp}", cfg.arch, cfg.value);
            if cfg.needs_branches() {
                let b = dec.branch.as_ref().unwrap();
                let len = match b {
                    ActionsOut::Discrete(x) => x.len(),
                    ActionsOut::Continuous(x) => x.len() / 2,
                };
                assert_eq!(len, rows * branch_len(n));
            }
        }
    }
}

/// The greedy branches decoded in groups (one branch at a time, or a few) give the values and
/// branch actions of the all-at-once decode, which the test above checks against the training
/// forward.
#[test]
fn greedy_branches_decoded_in_groups_equal_all_at_once() {
    for cfg in configs().into_iter().filter(|c| c.needs_branches()) {
        let net = net(&cfg, 4);
        let (rows, n) = (11, 7); // two decode chunks, the second partial
        let o = obs(rows, n, 3);
        let av = availability(&cfg, rows, n);
        let req = sampled_values(rows, n, &o, av.as_deref(), false);
        let all = Inference::new(&net).decode(&req, &mut rngs(rows, 5)).unwrap();
        let d = cfg.n_embd;
        for floats in [1, 3 * 8 * (n + 1) * d] {
            let grouped =
                Inference::new(&net).with_branch_cache_floats(floats).decode(&req, &mut rngs(rows, 5)).unwrap();
            assert_eq!(grouped.actions, all.actions);
            assert_eq!(grouped.branch, all.branch, "{:?}/{:?}: branch actions", cfg.arch, cfg.action);
            let dv = max_diff(&grouped.values, &all.values);
            assert!(dv < 1e-5, "{:?}/{:?} groups of {floats} floats: values differ by {dv}", cfg.arch, cfg.action);
        }
    }
}

#[test]
fn appended_token_values_equal_one_full_pass_per_agent() {
    for cfg in configs().into_iter().filter(|c| c.value == ValueMode::Srsv) {
        let net = net(&cfg, 2);
        let inf = Inference::new(&net);
        let n = 5;
        let o = obs(1, n, 9);
        let dec = sample_with_values(&inf, 1, n, &o, 3);
        for i in 0..n {
            // S_i: taken actions before i, then (greedy) the argmax of a full pass per agent.
            let seq: ActionsOut = match (&dec.actions, cfg.successors) {
                (a, Successors::Taken) => a.clone(),
                (ActionsOut::Discrete(taken), Successors::Greedy) => {
                    let mut s = taken.clone();
                    for k in i..n {
                        let b = TrainBatch {
                            rows: 1,
                            n,
                            obs: &o,
                            actions: HostActions::Discrete(&s),
                            available: None,
                            branch: None,
                        };
                        let logits = vec3(net.forward_policy_plain(&b).unwrap());
                        let row = &logits[k * 4..(k + 1) * 4];
                        s[k] = (0..4).fold(0, |best, j| if row[j] > row[best] { j } else { best }) as u32;
                    }
                    ActionsOut::Discrete(s)
                }
                (ActionsOut::Continuous(taken), Successors::Greedy) => {
                    let mut s = taken.clone();
                    for k in i..n {
                        let b = TrainBatch {
                            rows: 1,
                            n,
                            obs: &o,
                            actions: HostActions::Continuous(&s),
                            available: None,
                            branch: None,
                        };
                        let means = vec3(net.forward_policy_plain(&b).unwrap());
                        s[2 * k..2 * k + 2].copy_from_slice(&means[2 * k..2 * k + 2]);
                    }
                    ActionsOut::Continuous(s)
                }
            };
            let b = TrainBatch { rows: 1, n, obs: &o, actions: host(&seq), available: None, branch: None };
            let v_ref = net.reference_sequence_value(&b, i).unwrap();
            assert!(
                (v_ref - dec.values[i]).abs() < 1e-4,
                "{:?}/{:?} agent {i}: reference {v_ref} vs decode {}",
                cfg.arch,
                cfg.successors,
                dec.values[i]
            );
        }
    }
}

#[test]
fn later_actions_never_change_earlier_outputs() {
    for cfg in configs() {
        let net = net(&cfg, 3);
        let n = 6;
        let o = obs(1, n, 4);
        let inf = Inference::new(&net);
        let dec = sample_with_values(&inf, 1, n, &o, 8);
        for k in 0..n {
            // Change agent k's action (and keep the stored branch actions as data).
            let changed = match &dec.actions {
                ActionsOut::Discrete(a) => {
                    let mut a = a.clone();
                    a[k] = (a[k] + 1) % 4;
                    ActionsOut::Discrete(a)
                }
                ActionsOut::Continuous(a) => {
                    let mut a = a.clone();
                    a[2 * k] += 1.5;
                    a[2 * k + 1] -= 0.7;
                    ActionsOut::Continuous(a)
                }
            };
            let run = |acts: &ActionsOut| {
                let b = TrainBatch {
                    rows: 1,
                    n,
                    obs: &o,
                    actions: host(acts),
                    available: None,
                    branch: dec.branch.as_ref().map(host),
                };
                let p = net.forward_policy(&b).unwrap();
                let t = net.forward_train(&b).unwrap();
                (vec3(p.logits), vec2(p.values), vec3(t.log_prob))
            };
            let (l0, v0, lp0) = run(&dec.actions);
            let (l1, v1, lp1) = run(&changed);
            let w = l0.len() / n;
            let lw = lp0.len() / n;
            assert_eq!(&l0[..(k + 1) * w], &l1[..(k + 1) * w], "{:?}: policy of agents <= {k}", cfg.value);
            assert_eq!(&lp0[..k * lw], &lp1[..k * lw], "log-probs of agents < {k}");
            let prefix_causal = matches!(
                (cfg.value, cfg.successors),
                (ValueMode::SrsvPrefix, _) | (ValueMode::Srsv, Successors::Greedy) | (ValueMode::Mat, _)
            );
            if prefix_causal {
                assert_eq!(&v0[..=k], &v1[..=k], "{:?}/{:?}: values of agents <= {k}", cfg.value, cfg.successors);
            }
            if k + 1 < n && cfg.value != ValueMode::Mat && net.network().autoregressive() {
                assert_ne!(
                    &l0[(k + 1) * w..],
                    &l1[(k + 1) * w..],
                    "{:?}: later agents see agent {k}'s action",
                    cfg.arch
                );
            }
            if !net.network().autoregressive() {
                assert_eq!(l0, l1, "{:?}: no agent sees another's action", cfg.arch);
            }
        }
    }
}

#[test]
fn masked_actions_are_never_sampled_and_frequencies_match() {
    let cfg = SrsvConfig::new(OBS, ActionKind::Discrete { n: 4 }).with_value(ValueMode::Mat);
    let net = net(&cfg, 4);
    let inf = Inference::new(&net);
    let rows = 10_000;
    let o: Vec<f32> = obs(1, 1, 1).repeat(rows);
    let av: Vec<bool> = [true, false, true, true].repeat(rows);
    let dec = inf
        .decode(
            &DecodeRequest {
                rows,
                n: 1,
                obs: &o,
                available: Some(&av),
                greedy: false,
                values: false,
                keep_logits: true,
            },
            &mut rngs(rows, 11),
        )
        .unwrap();
    let ActionsOut::Discrete(a) = &dec.actions else { panic!() };
    assert!(a.iter().all(|&x| x != 1), "action 1 is unavailable");
    let logits = &dec.logits[..4];
    let z: f32 = [0, 2, 3].iter().map(|&j| logits[j].exp()).sum();
    for j in [0usize, 2, 3] {
        let p = logits[j].exp() / z;
        let freq = a.iter().filter(|&&x| x as usize == j).count() as f32 / rows as f32;
        assert!((freq - p).abs() < 0.02, "action {j}: frequency {freq} vs p {p}");
        assert!((dec.log_prob[a.iter().position(|&x| x as usize == j).unwrap()] - p.ln()).abs() < 1e-4);
    }
    // Greedy picks the most likely available action.
    let g = inf
        .decode(
            &DecodeRequest {
                rows: 1,
                n: 1,
                obs: &o[..OBS],
                available: Some(&av[..4]),
                greedy: true,
                values: false,
                keep_logits: false,
            },
            &mut rngs(1, 0),
        )
        .unwrap();
    let best = [0usize, 2, 3].into_iter().fold(0, |b, j| if logits[j] > logits[b] { j } else { b });
    assert_eq!(g.actions, ActionsOut::Discrete(vec![best as u32]));
}

#[test]
fn the_same_weights_run_at_8_and_1024_agents() {
    for arch in Arch::ALL {
        let value = if arch == Arch::Enc { ValueMode::Mat } else { ValueMode::SrsvPrefix };
        let cfg = SrsvConfig::new(OBS, ActionKind::Continuous { dim: 2 }).with_value(value).with_arch(arch);
        same_weights_at_8_and_1024(&cfg);
    }
}

fn same_weights_at_8_and_1024(cfg: &SrsvConfig) {
    let net = net(cfg, 5);
    let inf = Inference::new(&net);
    for n in [8usize, 1024] {
        let o = obs(1, n, 2);
        let dec = sample_with_values(&inf, 1, n, &o, 1);
        assert_eq!(dec.values.len(), n);
        let b = TrainBatch { rows: 1, n, obs: &o, actions: host(&dec.actions), available: None, branch: None };
        let t = net.forward_train(&b).unwrap();
        assert_eq!(t.log_prob.dims(), [1, n, 2]);
        let dv = max_diff(&dec.values, &vec2(t.values));
        assert!(dv < 1e-3, "{:?} n={n}: {dv}", cfg.arch);
    }
}

#[test]
fn gradients_reach_every_parameter_in_every_mode() {
    struct Check<'a> {
        grads: &'a GradientsParams,
        dead: Vec<String>,
        seen: usize,
    }
    impl ModuleVisitor for Check<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.seen += 1;
            match self.grads.get::<D>(p.id) {
                Some(g) if g.clone().abs().max().into_scalar::<f32>() > 0.0 => {}
                _ => self.dead.push(format!("{:?} {:?}", p.id, p.lazy_shape())),
            }
        }
    }
    for cfg in configs() {
        let dev = Device::flex().autodiff();
        let net = SrsvNet::new(&cfg, 7, &dev).unwrap();
        let inf = Inference::new(&net.valid());
        let (rows, n) = (4, 5);
        let o = obs(rows, n, 3);
        let dec = sample_with_values(&inf, rows, n, &o, 2);
        let b = TrainBatch {
            rows,
            n,
            obs: &o,
            actions: host(&dec.actions),
            available: None,
            branch: dec.branch.as_ref().map(host),
        };
        let out = net.forward_train(&b).unwrap();
        let loss = out.log_prob.sum() + out.entropy.sum() + out.values.sum();
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        let mut c = Check { grads: &grads, dead: vec![], seen: 0 };
        net.visit(&mut c);
        assert!(c.seen > 20);
        assert!(
            c.dead.is_empty(),
            "{:?}/{:?}/{:?}/{:?}: no gradient for {:?}",
            cfg.arch,
            cfg.action,
            cfg.value,
            cfg.successors,
            c.dead
        );
    }
}

#[test]
fn model_files_round_trip_and_refuse_a_different_config() {
    let dir = std::env::temp_dir().join(format!("srsv-model-{}", std::process::id()));
    let cfg = SrsvConfig::new(OBS, ActionKind::Discrete { n: 4 });
    let net = net(&cfg, 6);
    srsv_model::checkpoint::save_model(&net, &dir).unwrap();
    let back = srsv_model::checkpoint::load_model(&dir, &Device::flex(), Some(&cfg)).unwrap();
    let o = obs(2, 3, 1);
    let req = DecodeRequest { rows: 2, n: 3, obs: &o, available: None, greedy: true, values: true, keep_logits: true };
    let a = Inference::new(&net).decode(&req, &mut rngs(2, 1)).unwrap();
    let b = Inference::new(&back).decode(&req, &mut rngs(2, 1)).unwrap();
    assert_eq!(a, b);
    let other = SrsvConfig::new(OBS + 1, ActionKind::Discrete { n: 4 });
    let err = srsv_model::checkpoint::load_model(&dir, &Device::flex(), Some(&other)).unwrap_err().to_string();
    assert!(err.contains("obs_dim: 6") && err.contains("obs_dim: 7"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_encoder_only_network_has_no_appended_token_value() {
    let cfg = SrsvConfig::new(OBS, ActionKind::Discrete { n: 4 }).with_arch(Arch::Enc);
    let err = SrsvNet::new(&cfg, 1, &Device::flex()).unwrap_err().to_string();
    assert!(err.contains("model.arch = \"enc\"") && err.contains("model.value = \"mat\""), "{err}");
}

/// A model file written before architectures existed (no `arch` key: srsv at commit ea4d79b,
/// SMAC 3m, d = 8) loads as the transformer and decodes what that commit decoded (its greedy
/// evaluation was checked identical to the old binary's when the fixture was made).
#[test]
fn model_files_from_before_architectures_load_and_decode_the_same() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pre_arch_3m");
    let text = std::fs::read_to_string(dir.join("model.json")).unwrap();
    assert!(!text.contains("arch"), "the fixture predates the key");
    let net = srsv_model::checkpoint::load_model(&dir, &Device::flex(), None).unwrap();
    assert_eq!(net.config().arch, Arch::Transformer);
    let (rows, n) = (2, 3);
    let o: Vec<f32> = (0..rows * n * 33).map(|k| ((k as f32) * 0.61).sin()).collect();
    let req = DecodeRequest { rows, n, obs: &o, available: None, greedy: true, values: true, keep_logits: true };
    let dec = Inference::new(&net).decode(&req, &mut rngs(rows, 1)).unwrap();
    let got = serde_json::json!({
        "actions": match &dec.actions { ActionsOut::Discrete(a) => a.clone(), _ => unreachable!() },
        "values": dec.values,
        "log_prob": dec.log_prob,
    });
    let expected_path = dir.join("expected_decode.json");
    if std::env::var_os("SRSV_BLESS").is_some() {
        std::fs::write(&expected_path, serde_json::to_string_pretty(&got).unwrap()).unwrap();
    }
    let want: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&expected_path).unwrap()).unwrap();
    assert_eq!(got["actions"], want["actions"]);
    for key in ["values", "log_prob"] {
        let (g, w) = (got[key].as_array().unwrap(), want[key].as_array().unwrap());
        assert_eq!(g.len(), w.len());
        for (a, b) in g.iter().zip(w) {
            assert!((a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 1e-5, "{key}: {a} vs {b}");
        }
    }
}
