//! The paper's experiments reproduced (issue 17): Table 1's seven rows and Fig. 4's
//! ratio-distortion comparison. `pct-paper table1` and `pct-paper fig4` run them; the protocol
//! (voxel rule, ratio, budget) is in [`protocol`], the metrics in [`metrics`], the non-learned
//! competitors in [`baselines`], PointNet and DGCNN in [`encoders`].

pub mod baselines;
pub mod encoders;
pub mod metrics;
pub mod protocol;
