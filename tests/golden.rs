//! Golden bytes: the encoder's output and the decoder's points for the repository's fixtures under a
//! spread of settings, as SHA-256 digests recorded from the encoder before the codec was split by
//! job (issue 15). A refactoring must leave every byte alone; a deliberate format or encoder change
//! re-records them: `PCT_BLESS=1 cargo test --release --test golden -- --nocapture` prints the
//! table to paste below.
#![allow(clippy::unwrap_used)] // tests: a failed unwrap is a failed test

use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use pct::formats::{read, Format};
use pct::{Budget, Limits, PointCloud};
use sha2::{Digest, Sha256};
use std::path::Path;
use std::sync::Arc;

/// (case, SHA-256 of the `.pct` file, SHA-256 of the decoded cloud).
const GOLDEN: &[(&str, &str, &str)] = &[
    (
        "ouster default",
        "8266cf8e97af4dbd3fc997cea078b00fb5785634c02a7ae569f8f650cb4506e1",
        "85e0a41bedb77e2c3f0b36e472f10b40699f64cbd8ff91d8030afef1a6ed834b",
    ),
    (
        "ouster no-learned",
        "568634433f952abe8fd83065fb1c8f768d2868c7a0a791fc8229b60d3a423933",
        "bfbd93e6384d50e3b216191626d9a1534b9db185c5dbbc70c055d7bc3896587f",
    ),
    (
        "ouster 0.05 m no ring filter",
        "4d1ce6e66615a46f416bbfad4e4d519780792c27bc1ffcb98a22e191c7777ccd",
        "5db13133454a7a9bb97464a3c7bbc043a7c21512c78d07429d81252ca9cd2a06",
    ),
    (
        "ouster no-scan",
        "3c62f72c7ad0035a19ac1b5f63c90ea13dd219360bab28fefe42a387c8ded0d7",
        "42c6a55278e8f47c8a990ca17df6f02e4edec61cabcfec206b6dcdc3f4e59d63",
    ),
    (
        "ouster no-scan 4096-point chunks",
        "4082ca4b821affa2a2bf9218f9e7c85ac94700accbdcc786fc75ef380a5ebfa6",
        "040146cc5c2203b0ce7203b7dee1fe87dcb492e3054354317529441a1ba2e3bf",
    ),
    (
        "ouster 0.05 m",
        "eb221b05431aa7f473fcb82dcd035c84e33e35010122aef65561d3db36b40c7b",
        "721cd36ec8ad0bf04067192f49e5ed1bfc62f63b9a03de9f8219b08740f00518",
    ),
    (
        "ouster 0.1 m",
        "9c2dc6e1e43086b986c79965626685e9d273a3550e231f56c57337ee886a8006",
        "dd67d36b2e9628e07fbff350805123ef884f6972d7c16eddd85e6ae0018ce414",
    ),
    (
        "ouster 0.2 m",
        "3b88880d51683f8a9b8dcdea4808a7f3a3c7bb46b7143e6a2bf42b3fac63a4cf",
        "853bdb6020d9e59815a165b16b580fc37aa4efb019698a05d6298b93f461ebf5",
    ),
    (
        "ouster 0.3 m",
        "7a670d6d58ec340f936157b9a0072613a9fb1cae23781c85821ae39525154530",
        "c287b3afd7f353e4079373bbaad5e32f528cbc07e9e5b1b06d4386bc2f62d911",
    ),
    (
        "ouster 0.2 m merged with density",
        "676e14e47621a46b265d6e280511cac4e0e6c8e67919c1d81a667857724c95cd",
        "1e3b584df3a7e0dd5b5a187da751d5c1729406da62a3c9b103e9f33ccd7d2157",
    ),
    (
        "ouster 0.2 m merged without density",
        "7c41d04b6bc4cc8d8170025702b99ec5c560e6d0e6b3dad7b67c8cacfb6e5afe",
        "04c19eb718650ebe58db0bdaec194f4166599fc0205a726aa7080359ae62b7d4",
    ),
    (
        "ouster 0.1 m filter 1",
        "a7b9abb8ee292627a598ecfcbf6680254a92a6215f9f718c37e87e98ef8c1506",
        "94d9b23b5823164f731dfb368abd900f4dc48fde729bf1f71fbc28229da48107",
    ),
    (
        "ouster 0.1 m filter 2",
        "330ed0d9f2055295e219fa0564116af7dc205104ab1b1f6364ed335d50d81000",
        "facd87683ba43b655abea45ac6c9cd0fb4c2a5f12d5280748ff9d810efb6abdb",
    ),
    (
        "ouster 0.2 m refine none",
        "66e73e6b6105c6bc886a87bc2cc47b77d3b46f78bb0dce9264ce25e3255234e1",
        "2cc7438afcc711d873c2f19eca868383c4c4ba0374adda63b68aa7eccdf1d6b9",
    ),
    (
        "ouster 0.05 m no intensity",
        "d39dbdbf93a5858041bfbedd2675a72087d44372779d257949da7c6da02bf534",
        "f1787dad5710c5947f3e07264a082f72828ed40203c456d77251de63e0df12bd",
    ),
    (
        "ouster 0.05 m as 1.1",
        "4725a1c45e0dd9be6b44cee8cbb897f539b656fc2e508eccfd1d73c3c50ee908",
        "e4237fb05144d2c6b556f2ba71408940344bf6330924836d40b41071fabc1e51",
    ),
    (
        "ouster 0.2 m as 1.2",
        "1d8606694f317a336506d68ff9fdea0dc0bb1a23598d7ce53a70c8c9c452f232",
        "c77c997788e07c20736892ec19433302fb21ca1ed24a2686b920c868edab2a7b",
    ),
    (
        "ouster 0.2 m merged as 1.3",
        "5d6060de0efaf19b2e6ce243601b5ac14e17e96c2ac16e0142aac47fc274a6b9",
        "6e98e9702fdf46ed839df46a53372e8b1912b22bfe52ad7976b11a854cce368d",
    ),
    (
        "ouster 0.05 m intensity by point",
        "eb221b05431aa7f473fcb82dcd035c84e33e35010122aef65561d3db36b40c7b",
        "721cd36ec8ad0bf04067192f49e5ed1bfc62f63b9a03de9f8219b08740f00518",
    ),
    (
        "ouster odd voxels",
        "04b19107398ed38f632f5624abd71ebd87d0e948e94a1d5f5ff70b92c94cc970",
        "721cd36ec8ad0bf04067192f49e5ed1bfc62f63b9a03de9f8219b08740f00518",
    ),
    (
        "ouster learned 0.3 m",
        "5700d1841a411db022a6b3d745f769ea573c3638c7d7160a164732ea9db9ae10",
        "9bb292bed7289c0a8088f5566756c23484f6e8ed06fe880ad8f45351cbe7c291",
    ),
    (
        "ouster learned 0.3 m merged",
        "8235474e3a431c0ac11fa05308634d330cf7826a827f11328835e570c24e5ab3",
        "ac6c59b741cc51e8ec66fff2047bbe34a888a602fd7245834ed26cc47105ef1f",
    ),
    (
        "ouster learned 0.3 m no refine",
        "e8403b8a5156892a4b2c8360ef86b991044f041f4c34d563f0302b79bedb4b3b",
        "9fb6c2bfda188ca4d52ea5abba67764a2e787c871cf12b2d19c0330240467cb7",
    ),
    (
        "las/1.2-with-color.las 1 cm",
        "a7107f8fb40e8b7ce8b99353953e71f8bd4e65b1e326afe6a58c69ab4ca4b41a",
        "423e2b084458f884690fc504e9e245d78be7f89ddb434d47d5f86526c3263ee2",
    ),
    (
        "las/1.2-with-color.las 10 cm merged",
        "5608904a8beaaa7ef6b8fd4cea6f2ab744d1010b3f23cbd97d3e8b9ba14df47b",
        "1c3c87612fc47eeb40c148fde425849fc5326da4d653040621643b07bc622d43",
    ),
    (
        "las/1.2-with-color.las as 1.4",
        "7f7080484f09092715f4a628c875e9f76c9ca1345a4f66416cc50baeec17cfef",
        "d41484b80321f758ead918f8be30cb4bb6be6f76a709eced9f2359e8dbe78cd3",
    ),
    (
        "las/1.2-with-color.las as 1.5",
        "b14e7da904f9c840b4b3fd5eb754d0706f65c09b23f8e15ed3f4d25d6d8dffa1",
        "8f863a4329ceb9a0ed01cfb84c8a3d01779f9080b34c9ad1b76180a6db09f34d",
    ),
    (
        "las/1.2-with-color.las no flags",
        "f689ffc9a913f185d734f87695fdeb2d886b2390606d54769b07807cd0a4e6a9",
        "ee8d8657a98d2b8769f18f754b01f1cdedf8bf534030550edcc9e72ae5ca4db3",
    ),
    (
        "las/1.2-with-color.las LAS fields",
        "034a33d92204b1a20b361daaf3801d13c0ecf866957c148b2fd7404974bed7aa",
        "ce79cb8b900254ca202d346c2fc594cb9f864188b166628e907040e44575d773",
    ),
    (
        "las/1.2-with-color.las LAS fields as 1.14",
        "b599fef43d373b619d8e6e27b800dfca4986a2db8024c2d0a9759a717fbb108e",
        "ce79cb8b900254ca202d346c2fc594cb9f864188b166628e907040e44575d773",
    ),
    (
        "las/1.2-with-color.las LAS fields as 1.11",
        "399e0f6ce5d0aded0c8183e4e7365c431b5523b0067d3e0db555dcd5e3ddd565",
        "08841087a16f96e0f4b1b041255f5b059c7b894624c5ff6c992a22d2aef49e7b",
    ),
    (
        "las/1.2-with-color.las LAS fields as 1.8",
        "c58974925a3ed90b953a8b19ac1fe29d502ecaf74628cf9d7bd319722eb6ed88",
        "08841087a16f96e0f4b1b041255f5b059c7b894624c5ff6c992a22d2aef49e7b",
    ),
    (
        "las/fullwave.laz 1 cm",
        "412e57a4fd2388a76d937bf20a91f0bf758dd360c5e31e024704dd6fee43aa3c",
        "4d3852135fccbb584911941a12f22f207aece38cd34224b2e9653c1a8baf9ee8",
    ),
    (
        "las/fullwave.laz 10 cm merged",
        "df0877fbcea067b6c6adb41a9ea88b4a2ae259ebb326e8662b0a8c84c9ea42eb",
        "0c79e18dadd7dfb0c5bfee96b719988e765b0c1a89f8f5b9f672a5f48f8a0cb3",
    ),
    (
        "las/fullwave.laz as 1.4",
        "4115bc9d70d5f9552fe21be73622bdff734882d86f6f25e3485b3ae24fcb16cd",
        "e62c423688ec8ffeecf1106b990879c19d144cc98c0296250cd754ec0956e176",
    ),
    (
        "las/fullwave.laz as 1.5",
        "adf3a23f70e922cb6df033323b9ff61ead8d8f26092f75c258e84fc2c889acbe",
        "707d2c0ff6e2d2a8eed60dfba95d571dac62d62cf70023606bad7ea48bdf34c5",
    ),
    (
        "las/fullwave.laz no flags",
        "145b2679d60bd6e2a8394efef6bc3f7c6cfa7bfd3b278b8c581ac1464fb3ca1c",
        "7a62795aa94f947b6b8a040d6aac81b56246a49fa9654b2c168463e50549cef1",
    ),
    (
        "las/fullwave.laz LAS fields",
        "feddbb432ead965f2f12aafc669dc4426ec657815f329cf4d428029b45bd7e9f",
        "1388ec6cdeb2bd4cbd4cd8be90a5d894be484a0be5531198fb69a4c5d8a0869d",
    ),
    (
        "las/fullwave.laz LAS fields as 1.14",
        "1d3d1ce18ea9e906339315cad003ed49070be7c3a7671ad0811edfb784fdf4b7",
        "1388ec6cdeb2bd4cbd4cd8be90a5d894be484a0be5531198fb69a4c5d8a0869d",
    ),
    (
        "las/fullwave.laz LAS fields as 1.11",
        "a77e2243f3fd165d96c25fa9417642639ba9c7a412f32fcd17f28ba47b14984c",
        "1388ec6cdeb2bd4cbd4cd8be90a5d894be484a0be5531198fb69a4c5d8a0869d",
    ),
    (
        "las/fullwave.laz LAS fields as 1.8",
        "86ff41180b2d465acb2cfb096d693e4b2c6c52bdd5a1262b83488c9099156314",
        "91a930b3905e0759961abcd80905af150d386ec2ac4c78ed20d6ac628dea586e",
    ),
    (
        "kitti-raw-6000.bin 1 mm",
        "40addfa996fe1dcaeefdcbe969c6d2da9355336c51587a3cee506be6397238f7",
        "d9ae7be7fef0037f120a7364ab03d715c66cc5d00c98240d9310d10ba65b3c1d",
    ),
    (
        "kitti-raw-6000.bin 1 mm as 1.10",
        "cb803ff0fbc1864fa6735bed712734dad03b4d177141141b2192d7e01d5e4aff",
        "d9ae7be7fef0037f120a7364ab03d715c66cc5d00c98240d9310d10ba65b3c1d",
    ),
    (
        "ply/bun000_head2000.ply 1 mm",
        "954f9bbc2a228a14d62522dc6fdc4c54d888e0ff60e3044511d9b32410d378cd",
        "d00b2ebcd6e7c884fc7b39fdbc1b4bfe87dc0bb459be96003bcc6e462d196b06",
    ),
    (
        "ply/bun000_head2000.ply 1 cm",
        "d968539e780f8cd3afc2be7761426d1ec86b2912c221aeea35a75909a3601475",
        "0ea56a14b4009530dd0e0b90334ddfbc5e57724028bd1fd507787a0f16f9fccd",
    ),
    (
        "ply/bun000_head2000.ply 5 cm merged",
        "ee69e55858080addfeab118b48c4c6caff675bfe578d18ec7c8fcea48aca3538",
        "10f6011d460110cb2d3354987e9b03a28864fa67cd986d99dedeff14b7db65b4",
    ),
    (
        "ply/hdl32e_head4000.ply 1 mm",
        "b491ccb85781f8c6179d7a36e9524993ead518eb8f7c488384a97b9ad29ab527",
        "cf6d3be923ce00ff7650f99ae07ea692dffc3e1d381d5a18fe5c6da8e9f33c12",
    ),
    (
        "ply/hdl32e_head4000.ply 1 cm",
        "7986aa40bab12148ecf2f60feb429d541c9a7e7e63a5cb50a57ad46354a1fc8e",
        "9a2f668a31de7d059e496e3243f6849f66f12d59d42dc526a9202449edf874af",
    ),
    (
        "ply/hdl32e_head4000.ply 5 cm merged",
        "dd374931dd24bd6aa640593a78b353a88e88964eec59552c71ecd3da8cf91f2a",
        "675595686c1b1454387e32a8fc2a3d78a4b5d7ef48462a88f4e94b35e048f903",
    ),
    (
        "pcd/bun0.pcd 1 mm",
        "36636192b0ace12384809b8f9ab7101366b98692e92b6aa4451a01e5b1a2b67b",
        "30402e98a0c832b34797bfea731ddde147d9021605da55ddcef7b514e3b81066",
    ),
    (
        "pcd/bun0.pcd 1 cm",
        "679629b0ef19d4fc6befd78154c5f43c726e6f72497c5df0d5c2802949a8a2e4",
        "bfe4e4a899b12016caec28d5a4b74dc6efbe809a0aff36eb8501d74f55260079",
    ),
    (
        "pcd/bun0.pcd 5 cm merged",
        "18d7a50532d50aa9b805264980b90ff6a5b47f07d5dfae430e3b4e335a28b22b",
        "01e9980bb41b9c47bcbea547a4e301d8943d07387b143d86450713751987f873",
    ),
    (
        "pcd/car6.pcd 1 mm",
        "c5d7ea0ba3aada8966b21c9a83187abde19ab9e305a64d083ae6708d09d2122e",
        "ac03c470c0ea50388c7730a15bbe7bef80b725ea4593fe2b16856a632d58a8fe",
    ),
    (
        "pcd/car6.pcd 1 cm",
        "4292eaab84b9e15d191984e5fe4fae8f3ab5f497fcae9e96079f816ff8538379",
        "c1dec79d71e3f7e8bfbb457161f124de37650fd0e4882b552f2d30a275b2f737",
    ),
    (
        "pcd/car6.pcd 5 cm merged",
        "cdcdb21fac6dd5737d7bbf39201a9a61d81d78ad8a3ff426e48410f427d31ee5",
        "da96f24c718da36631300b8dc7ad85232892950314855694470373affa2dd907",
    ),
    (
        "ply/hdl32e_head4000.ply 1 mm as 1.14",
        "50cde873e00b25f1b60ceeaeb688fecb5943231c9169749788ff4aebace3a552",
        "1c107355473fd9c2af2ac9c816858c5bb32cfdaf3a7434298762bfb1c4dfd297",
    ),
    (
        "ply/hdl32e_head4000.ply 1 cm as 1.14",
        "e96988e65d6ec03d6e77810eb1218558b7d267053af8e387fff715ddd1453dc4",
        "0d3d43740f5c9cf4ad7f3f84b2ca4513a6dc82087b8d8ae17b06202c6564886d",
    ),
    (
        "ply/hdl32e_head4000.ply 1 cm keep order",
        "e96988e65d6ec03d6e77810eb1218558b7d267053af8e387fff715ddd1453dc4",
        "0d3d43740f5c9cf4ad7f3f84b2ca4513a6dc82087b8d8ae17b06202c6564886d",
    ),
];

fn fixture(rel: &str) -> PointCloud {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata").join(rel);
    let bytes = std::fs::read(&path).unwrap();
    let format = Format::from_extension(&path).unwrap();
    read(&bytes, format, &Budget::new(Limits::default())).unwrap()
}

fn hex(digest: impl AsRef<[u8]>) -> String {
    digest.as_ref().iter().map(|b| format!("{b:02x}")).collect()
}

/// Every decoded value, bit for bit, in decoding order.
fn cloud_digest(c: &PointCloud) -> String {
    let mut h = Sha256::new();
    h.update((c.len() as u64).to_le_bytes());
    for p in &c.positions {
        p.iter().for_each(|v| h.update(v.to_bits().to_le_bytes()));
    }
    let tag = |h: &mut Sha256, t: &[u8], present: bool| {
        h.update(t);
        h.update([present as u8]);
    };
    tag(&mut h, b"intensity", c.intensity.is_some());
    c.intensity.iter().flatten().for_each(|v| h.update(v.to_bits().to_le_bytes()));
    tag(&mut h, b"class", c.classification.is_some());
    c.classification.iter().for_each(|v| h.update(v));
    tag(&mut h, b"returns", c.returns.is_some());
    c.returns.iter().flatten().for_each(|r| h.update(r));
    tag(&mut h, b"flags", c.flags.is_some());
    c.flags.iter().for_each(|v| h.update(v));
    tag(&mut h, b"colour", c.colour.is_some());
    c.colour.iter().flatten().for_each(|rgb| rgb.iter().for_each(|v| h.update(v.to_le_bytes())));
    // Files without LAS fields (spec §8.11) hash as they did before there were any.
    if let Some(f) = &c.las_fields {
        h.update(b"las fields");
        h.update(format!("{f:?}").as_bytes());
    }
    hex(h.finalize())
}

/// The cases: name, cloud, options.
fn cases() -> Vec<(String, PointCloud, EncodeOptions)> {
    let ouster = fixture("ouster-os0-32.bin");
    let mut out = Vec::new();
    let mut add =
        |name: &str, cloud: &PointCloud, opts: EncodeOptions| out.push((name.to_string(), cloud.clone(), opts));
    let at = |step: f64| EncodeOptions { step, ..Default::default() };

    // The sweep: the default (1 cm, scan order tried), the grid only, and coarser steps.
    add("ouster default", &ouster, EncodeOptions::default());
    // Without the trained parts (pct-enc --no-learned) or the ring filter alone: the file a 1.11
    // encoder wrote, byte for byte (spec §10.5).
    add("ouster no-learned", &ouster, EncodeOptions { trained: false, ..Default::default() });
    add("ouster 0.05 m no ring filter", &ouster, EncodeOptions { scan_refine: false, ..at(0.05) });
    add("ouster no-scan", &ouster, EncodeOptions { scan: false, ..Default::default() });
    add("ouster no-scan 4096-point chunks", &ouster, EncodeOptions { scan: false, chunk_points: 4096, ..at(0.01) });
    for step in [0.05, 0.1, 0.2, 0.3] {
        add(&format!("ouster {step} m"), &ouster, at(step));
    }
    add("ouster 0.2 m merged with density", &ouster, EncodeOptions { merge_duplicates: true, ..at(0.2) });
    add(
        "ouster 0.2 m merged without density",
        &ouster,
        EncodeOptions { merge_duplicates: true, density: false, ..at(0.2) },
    );
    add("ouster 0.1 m filter 1", &ouster, EncodeOptions { refine: Some(1), ..at(0.1) });
    add("ouster 0.1 m filter 2", &ouster, EncodeOptions { refine: Some(2), ..at(0.1) });
    add("ouster 0.2 m refine none", &ouster, EncodeOptions { refine: None, ..at(0.2) });
    add("ouster 0.05 m no intensity", &ouster, EncodeOptions { intensity: false, ..at(0.05) });
    // What `pct-enc --max-version` asks for: 1.1 (no refinement), 1.2, 1.3 (intensity as before).
    let v11 = EncodeOptions { refine: None, density: false, intensity_by_cell: false, scan: false, ..at(0.05) };
    add("ouster 0.05 m as 1.1", &ouster, v11.clone());
    add("ouster 0.2 m as 1.2", &ouster, EncodeOptions { refine: Some(3), density: false, ..v11.clone() });
    add(
        "ouster 0.2 m merged as 1.3",
        &ouster,
        EncodeOptions { refine: Some(3), merge_duplicates: true, ..v11.clone() },
    );
    add("ouster 0.05 m intensity by point", &ouster, EncodeOptions { intensity_by_cell: false, ..at(0.05) });
    add("ouster odd voxels", &ouster, EncodeOptions { voxel_size: Some([0.5, 1.3, 2.0]), ..at(0.05) });

    // The learned mode with the embedded l = 9 model at 30 cm, direct and merged.
    let model = Arc::new(pct::learned::embedded_for_code_len(9).unwrap().load().unwrap());
    let learned = EncodeOptions { learned: Some(model), ..at(0.3) };
    add("ouster learned 0.3 m", &ouster, learned.clone());
    add("ouster learned 0.3 m merged", &ouster, EncodeOptions { merge_duplicates: true, ..learned.clone() });
    add("ouster learned 0.3 m no refine", &ouster, EncodeOptions { refine: None, ..learned });

    // LAS with classes, returns, flags and colour; and without each, as a 1.4 or 1.5 file would be.
    for las in ["las/1.2-with-color.las", "las/fullwave.laz"] {
        let cloud = fixture(las);
        let opts = EncodeOptions { step: 0.01, source_format: 4, ..Default::default() };
        add(&format!("{las} 1 cm"), &cloud, opts.clone());
        add(
            &format!("{las} 10 cm merged"),
            &cloud,
            EncodeOptions { step: 0.1, merge_duplicates: true, ..opts.clone() },
        );
        add(
            &format!("{las} as 1.4"),
            &cloud,
            EncodeOptions { classification: false, returns: false, flags: false, colour: false, ..opts.clone() },
        );
        add(&format!("{las} as 1.5"), &cloud, EncodeOptions { colour: false, ..opts.clone() });
        add(&format!("{las} no flags"), &cloud, EncodeOptions { flags: false, step: 0.05, ..opts.clone() });
        // Every field of the records too (spec §8.11, 1.8), at the tiles' own scale.
        let scale = cloud.las.as_ref().unwrap().finest_scale();
        let fields = EncodeOptions { las_fields: true, step: scale, ..opts };
        // In the records layout (spec §8.12, 1.14; its lean models, §8.12.1, 1.16), the default there.
        add(&format!("{las} LAS fields"), &cloud, fields.clone());
        // With the models of 1.14 (before the lean ones, §8.12.1): its bytes then.
        add(&format!("{las} LAS fields as 1.14"), &cloud, EncodeOptions { records_lean: false, ..fields.clone() });
        // On the grid, each chunk in its acquisition order (§8.11.9, 1.11).
        let grid = EncodeOptions { keep_order: Some(false), ..fields };
        add(&format!("{las} LAS fields as 1.11"), &cloud, grid.clone());
        // And in chunk order, as 1.8 (before the acquisition order, §8.11.9) coded them.
        add(&format!("{las} LAS fields as 1.8"), &cloud, EncodeOptions { las_order: false, ..grid });
    }
    // A sweep on its own 1 mm grid: scan order with cells (1.10).
    add("kitti-raw-6000.bin 1 mm", &fixture("kitti-raw-6000.bin"), at(0.001));
    // And without the shot layout (1.12), as 1.10 coded it.
    add(
        "kitti-raw-6000.bin 1 mm as 1.10",
        &fixture("kitti-raw-6000.bin"),
        EncodeOptions { scan_shots: false, ..at(0.001) },
    );
    for other in ["ply/bun000_head2000.ply", "ply/hdl32e_head4000.ply", "pcd/bun0.pcd", "pcd/car6.pcd"] {
        let cloud = fixture(other);
        add(&format!("{other} 1 mm"), &cloud, at(0.001));
        add(&format!("{other} 1 cm"), &cloud, at(0.01));
        add(&format!("{other} 5 cm merged"), &cloud, EncodeOptions { merge_duplicates: true, ..at(0.05) });
    }
    // The HDL-32E sweep is written column after column: 1.15 codes it in its sensor's order
    // (§8.10.3); in the input's order, as 1.14 coded it, it takes the beam layout (1.9).
    let hdl32e = fixture("ply/hdl32e_head4000.ply");
    for (name, step) in [("1 mm", 0.001), ("1 cm", 0.01)] {
        let input_order = EncodeOptions { scan_sensor_order: false, ..at(step) };
        add(&format!("ply/hdl32e_head4000.ply {name} as 1.14"), &hdl32e, input_order);
    }
    // In its own order (`--keep-order`): a sweep scan order codes, in scan order.
    add("ply/hdl32e_head4000.ply 1 cm keep order", &hdl32e, EncodeOptions { keep_order: Some(true), ..at(0.01) });
    out
}

#[test]
fn encoder_and_decoder_output_are_unchanged() {
    let bless = std::env::var_os("PCT_BLESS").is_some();
    let mut mismatches = Vec::new();
    let cases = cases();
    // What the cases cover: format versions, scan order, learned voxels.
    let (mut versions, mut scan, mut learned) = (std::collections::BTreeSet::new(), 0, 0);
    for (name, cloud, opts) in &cases {
        let file = encode(cloud, opts).unwrap();
        let decoded = decode(&file, &DecodeOptions::default()).unwrap();
        versions.insert(decoded.header.version_minor);
        scan += decoded.header.is_scan() as usize;
        learned += (decoded.modes[1] > 0) as usize;
        let (file_sha, cloud_sha) = (hex(Sha256::digest(&file)), cloud_digest(&decoded.cloud));
        if bless {
            println!("    (\"{name}\", \"{file_sha}\", \"{cloud_sha}\"),");
            continue;
        }
        match GOLDEN.iter().find(|g| g.0 == name) {
            Some(g) if g.1 == file_sha && g.2 == cloud_sha => {}
            Some(g) => {
                mismatches.push(format!("{name}: file {file_sha} (was {}), decoded {cloud_sha} (was {})", g.1, g.2))
            }
            None => mismatches.push(format!("{name}: not in the table")),
        }
    }
    assert_eq!(
        versions.into_iter().collect::<Vec<_>>(),
        (1..=pct::container::version::NEWEST_MINOR).collect::<Vec<u16>>(),
        "every format version"
    );
    assert!(scan > 0 && learned >= 2, "{scan} scan-order files, {learned} with learned voxels");
    assert!(bless || GOLDEN.len() == cases.len(), "{} recorded cases, {} run", GOLDEN.len(), cases.len());
    assert!(mismatches.is_empty(), "output changed:\n{}", mismatches.join("\n"));
}

/// The same bytes whatever the thread count, for a case of many chunks.
#[test]
fn thread_count_does_not_change_the_bytes() {
    let cloud = fixture("ouster-os0-32.bin");
    let opts = |threads| EncodeOptions { step: 0.05, chunk_points: 2048, threads, ..Default::default() };
    assert_eq!(encode(&cloud, &opts(1)).unwrap(), encode(&cloud, &opts(3)).unwrap());
}
