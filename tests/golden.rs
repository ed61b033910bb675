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
        "ouster 0.2 m merged with density as 1.3",
        "2ef3d95d479e9f9d9b9b83ca922041a26699d2b5b23aa4f8675fa9e3ecb0acd1",
        "1e3b584df3a7e0dd5b5a187da751d5c1729406da62a3c9b103e9f33ccd7d2157",
    ),
    (
        "las/1.2-with-color.las as 1.6",
        "a7107f8fb40e8b7ce8b99353953e71f8bd4e65b1e326afe6a58c69ab4ca4b41a",
        "423e2b084458f884690fc504e9e245d78be7f89ddb434d47d5f86526c3263ee2",
    ),
    (
        "las/fullwave.laz as 1.6",
        "412e57a4fd2388a76d937bf20a91f0bf758dd360c5e31e024704dd6fee43aa3c",
        "4d3852135fccbb584911941a12f22f207aece38cd34224b2e9653c1a8baf9ee8",
    ),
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
        "806f38e42ebe867a1bc8443fa9c8452ab14bb22cef4bb889c2ec0b4aeea03e81",
        "42c6a55278e8f47c8a990ca17df6f02e4edec61cabcfec206b6dcdc3f4e59d63",
    ),
    (
        "ouster no-scan 4096-point chunks",
        "32b04544243034733a7073f19d77d4c109418a72962c3f1fa9183d134c4e61e0",
        "040146cc5c2203b0ce7203b7dee1fe87dcb492e3054354317529441a1ba2e3bf",
    ),
    (
        "ouster 0.05 m",
        "eb221b05431aa7f473fcb82dcd035c84e33e35010122aef65561d3db36b40c7b",
        "721cd36ec8ad0bf04067192f49e5ed1bfc62f63b9a03de9f8219b08740f00518",
    ),
    (
        "ouster 0.1 m",
        "6d3c44d4a64c4d4243621766d48a62ab57f0b9fe458680df1b0f9707c1b23368",
        "dd67d36b2e9628e07fbff350805123ef884f6972d7c16eddd85e6ae0018ce414",
    ),
    (
        "ouster 0.2 m",
        "400103d0e98414019598dcb61e8aca93378f7ef5ae93c2ce2dcb92de2e681ab2",
        "853bdb6020d9e59815a165b16b580fc37aa4efb019698a05d6298b93f461ebf5",
    ),
    (
        "ouster 0.3 m",
        "dea65497a011b8bda8e7dfe0912e832947e9b57d9d8da4533429e52be03b2f88",
        "c287b3afd7f353e4079373bbaad5e32f528cbc07e9e5b1b06d4386bc2f62d911",
    ),
    (
        "ouster 0.2 m merged with density",
        "63d6df2571f67078f18406e74e92d7c56a2672e8aeecf3919bb334d0ffd4852d",
        "1e3b584df3a7e0dd5b5a187da751d5c1729406da62a3c9b103e9f33ccd7d2157",
    ),
    (
        "ouster 0.05 m merged in scan order",
        "f359969a587bcdfd82f4a98600548807ce8c8198c9df13a8b7bb8d58c324a421",
        "bf8adfa888e56e3e3b4805971d0df094eb6b4bf4d1cec80d380dd038bfa03817",
    ),
    (
        "ouster 0.2 m merged without density",
        "6f1dfc1f9710734f45025629fefe21176f18b8aabcd1d18367c37b0283d5f606",
        "04c19eb718650ebe58db0bdaec194f4166599fc0205a726aa7080359ae62b7d4",
    ),
    (
        "ouster 0.1 m filter 1",
        "1cfcc89212414b90c157dbfc08a5ff2e835cd83e17cb5ac712ea1a7bfbf94e0e",
        "94d9b23b5823164f731dfb368abd900f4dc48fde729bf1f71fbc28229da48107",
    ),
    (
        "ouster 0.1 m filter 2",
        "862d9aad3dacf17641f178465f8a684956e2b39a142bedbe158e324e6149dc9d",
        "facd87683ba43b655abea45ac6c9cd0fb4c2a5f12d5280748ff9d810efb6abdb",
    ),
    (
        "ouster 0.2 m refine none",
        "1a95b4587291bb4060ed3674c143fd09a4264ef120ed73d1b2d3ce59f2691f52",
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
        "538449d7b0559fe28102cc73b953b820e216fb300932c99303df3e1a69691d67",
        "9bb292bed7289c0a8088f5566756c23484f6e8ed06fe880ad8f45351cbe7c291",
    ),
    (
        "ouster learned 0.3 m merged",
        "502aead1aef9bcf06860c6df22cfa6302911bac75c4f144d7bba5e435a7d9df1",
        "ac6c59b741cc51e8ec66fff2047bbe34a888a602fd7245834ed26cc47105ef1f",
    ),
    (
        "ouster learned 0.3 m no refine",
        "cbb8de9a873cb4a0260cefda8bd406b327e535dfdb5316cee4789dd464912470",
        "f4dead758e2fa3fdc591afc6fcf42353237edb901b51b01e6bbd9e44fdcc2e1d",
    ),
    (
        "las/1.2-with-color.las 1 cm",
        "0cffdc245b4e114312ecc079b9b76d3ea52fde77eafa9ace47acd210138e3539",
        "423e2b084458f884690fc504e9e245d78be7f89ddb434d47d5f86526c3263ee2",
    ),
    (
        "las/1.2-with-color.las 10 cm merged",
        "501367f58e30865cd638d017d9ceec788bef67ba552da0680456b9a18057058b",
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
        "4be3ec2e1c8ed1d8854774f8161077638fcc64c0bbfd4229461aa5ac4816044b",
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
        "8f0f733ec5f63e7bcc30b3d69ae15ae6f9b28608dc58eb8a7c133d285db11098",
        "4d3852135fccbb584911941a12f22f207aece38cd34224b2e9653c1a8baf9ee8",
    ),
    (
        "las/fullwave.laz 10 cm merged",
        "ba8e2ce6d81e05bc3f9fd6fde93f0409f839639de332806fa00ad2942e5133e8",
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
        "1e7b9bddec68597c8b5ff201d81637777caf50134b2d45d395ab202f77e26447",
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
        "b454599b6195bd7331dcbd44e706f435d783e2d35232c922c88e67c4a50def33",
        "0ea56a14b4009530dd0e0b90334ddfbc5e57724028bd1fd507787a0f16f9fccd",
    ),
    (
        "ply/bun000_head2000.ply 5 cm merged",
        "2551bb1027491fd61e8b55e368fb53bc74866f4acde2fd96f85d4a2705f72e95",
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
        "7edece5f4d1cbbcc020f50436461bfc32b645fa4b7f409a934984f92c278f1be",
        "675595686c1b1454387e32a8fc2a3d78a4b5d7ef48462a88f4e94b35e048f903",
    ),
    (
        "pcd/bun0.pcd 1 mm",
        "e42c8e0895283616b3a6e641fbd17bf400baa3b26f1f25e5e31dda79a4a2bc03",
        "30402e98a0c832b34797bfea731ddde147d9021605da55ddcef7b514e3b81066",
    ),
    (
        "pcd/bun0.pcd 1 cm",
        "25b0ec5331c910554dd207ca819114e444deca09347cc9229c2344ca1f121759",
        "bfe4e4a899b12016caec28d5a4b74dc6efbe809a0aff36eb8501d74f55260079",
    ),
    (
        "pcd/bun0.pcd 5 cm merged",
        "66b8aace73cfb7d2bef10569f017ecb2f4be5c03c08424e24c9a817730e88034",
        "01e9980bb41b9c47bcbea547a4e301d8943d07387b143d86450713751987f873",
    ),
    (
        "pcd/car6.pcd 1 mm",
        "df50fb40567bc11aa20570ffa0731656a744c953d7a19880d9c88985ace9d42c",
        "ac03c470c0ea50388c7730a15bbe7bef80b725ea4593fe2b16856a632d58a8fe",
    ),
    (
        "pcd/car6.pcd 1 cm",
        "f4ad50f803ab37545cc43293934bf46d1a9c5945950a717fa409e7c801249d63",
        "c1dec79d71e3f7e8bfbb457161f124de37650fd0e4882b552f2d30a275b2f737",
    ),
    (
        "pcd/car6.pcd 5 cm merged",
        "69b32de02decab21a76bb87db2fbe1bdab9f999788fc151d127dbf2f0228d087",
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
    // In scan order, runs of one cell coded once and a density table for scan files (1.18).
    add(
        "ouster 0.05 m merged in scan order",
        &ouster,
        EncodeOptions { merge_duplicates: true, chunk_points: 4096, ..at(0.05) },
    );
    add(
        "ouster 0.2 m merged without density",
        &ouster,
        EncodeOptions { merge_duplicates: true, density: false, ..at(0.2) },
    );
    add("ouster 0.1 m filter 1", &ouster, EncodeOptions { refine: Some(1), ..at(0.1) });
    add("ouster 0.1 m filter 2", &ouster, EncodeOptions { refine: Some(2), ..at(0.1) });
    add("ouster 0.2 m refine none", &ouster, EncodeOptions { refine: None, ..at(0.2) });
    add("ouster 0.05 m no intensity", &ouster, EncodeOptions { intensity: false, ..at(0.05) });
    // What `pct-enc --max-version` asks for: 1.1 (no refinement), 1.2, 1.3 (intensity as before),
    // all with fresh direct contexts (before 1.17's trained ones, spec §8.3.8).
    let v11 = EncodeOptions {
        refine: None,
        density: false,
        intensity_by_cell: false,
        scan: false,
        context_priors: false,
        ..at(0.05)
    };
    add("ouster 0.05 m as 1.1", &ouster, v11.clone());
    add("ouster 0.2 m as 1.2", &ouster, EncodeOptions { refine: Some(3), density: false, ..v11.clone() });
    add(
        "ouster 0.2 m merged as 1.3",
        &ouster,
        EncodeOptions { refine: Some(3), merge_duplicates: true, ..v11.clone() },
    );
    // The density table with intensities as 1.3 coded them and fresh direct contexts: a 1.3 file.
    let v13 = EncodeOptions { merge_duplicates: true, intensity_by_cell: false, context_priors: false, ..at(0.2) };
    add("ouster 0.2 m merged with density as 1.3", &ouster, v13);
    add("ouster 0.05 m intensity by point", &ouster, EncodeOptions { intensity_by_cell: false, ..at(0.05) });
    add("ouster odd voxels", &ouster, EncodeOptions { voxel_size: Some([0.5, 1.3, 2.0]), ..at(0.05) });

    // The learned mode with the embedded l = 9 model at 30 cm, direct and merged.
    let model = Arc::new(pct::learned::embedded_for_code_len(9).unwrap().load().unwrap());
    let learned = EncodeOptions { learned: Some(model), ..at(0.3) };
    add("ouster learned 0.3 m", &ouster, learned.clone());
    add("ouster learned 0.3 m merged", &ouster, EncodeOptions { merge_duplicates: true, ..learned.clone() });
    add("ouster learned 0.3 m no refine", &ouster, EncodeOptions { refine: None, ..learned });

    // LAS with classes, returns, flags and colour; and without each, as a 1.4 or 1.5 file would be
    // (with fresh direct contexts, as before 1.17: spec §8.3.8).
    for las in ["las/1.2-with-color.las", "las/fullwave.laz"] {
        let cloud = fixture(las);
        let opts = EncodeOptions { step: 0.01, source_format: 4, ..Default::default() };
        let old = EncodeOptions { context_priors: false, ..opts.clone() };
        add(&format!("{las} 1 cm"), &cloud, opts.clone());
        add(
            &format!("{las} 10 cm merged"),
            &cloud,
            EncodeOptions { step: 0.1, merge_duplicates: true, ..opts.clone() },
        );
        add(
            &format!("{las} as 1.4"),
            &cloud,
            EncodeOptions { classification: false, returns: false, flags: false, colour: false, ..old.clone() },
        );
        add(&format!("{las} as 1.5"), &cloud, EncodeOptions { colour: false, ..old.clone() });
        add(&format!("{las} as 1.6"), &cloud, old.clone());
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
        add(&format!("{las} LAS fields as 1.11"), &cloud, EncodeOptions { context_priors: false, ..grid.clone() });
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
