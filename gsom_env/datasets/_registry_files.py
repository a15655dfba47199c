"""File table of the data registry: (path in the dataset folder, SHA-256, size in bytes) per dataset.

Generated from the shared copies named in each dataset's SOURCE.md (the gzip-compressed copies hashed
uncompressed, as upstream serves them); ``python -m gsom_env.datasets.registry --table NAME DIR`` prints
the table of a local copy. The NGSIM pair files follow one name pattern (``_ngsim_pair``)."""


def _ngsim_pair(split: str, period: str, follower: int, leader: int, k: int) -> str:
    return (
        f"{split}/ngsim_final_I80_trajectories-{period}_runfinal_I80_trajectories-{period}_f{follower}_l{leader}"
        f"_{k:05d}.csv"
    )


FILES = {
    "openacc_astazero_pairs": (
        ("extraction_config.json", "1d071f990f6f784080a5d3048949ba457b6a1bd75f37b1b8beb42703bdac8737", 304),
        ("manifest.csv", "a3cc085591b1c742a211c9b039973a6c9a0325b1fd9f713af1c39ac8ead3fabf", 12521),
        (
            "oa_pair_040719_platoon10_f2_Audi_A6.csv",
            "7401d881d5f1232a4a3f6528162d78158e73a4f1956302408c2efa81f8821a53",
            2155477,
        ),
        (
            "oa_pair_040719_platoon10_f3_BMW_X5.csv",
            "75d1d4f6e58855350ba7df82c8a84df3149a96a42c95d6123c608404ffe1054b",
            2154701,
        ),
        (
            "oa_pair_040719_platoon10_f4_Mercedes_AClass.csv",
            "1242538f9437169886e9cf0b38229a280053199b6e4a0f20de11beb7e6e8e309",
            2156830,
        ),
        (
            "oa_pair_040719_platoon10_f5_Tesla_Model3.csv",
            "7d60de48e370eb5ed431c3f51ac384e5d299abccd857401e54f13b9b7008bdf6",
            2157896,
        ),
        (
            "oa_pair_040719_platoon3_f2_Tesla_Model3.csv",
            "7b43bcc4cec30af12d9c565acce8374dc2ec0922290ab18be599cf2a43ca9cd4",
            2753231,
        ),
        (
            "oa_pair_040719_platoon3_f3_BMW_X5.csv",
            "b78d9f8e19d8c3fb3ae64b60042481b399d233a1ae135cad3a81a9777d38c139",
            2739507,
        ),
        (
            "oa_pair_040719_platoon3_f4_Audi_A6.csv",
            "a61475cec3dd0e129698f4424f2d43d740311046e4a6a770e96b2df8f8e5e6ec",
            2731830,
        ),
        (
            "oa_pair_040719_platoon3_f5_Mercedes_AClass.csv",
            "a1e388514157584653231e45bd4ff2452a70c4e508d12ae802effdacfff5f5dc",
            2742597,
        ),
        (
            "oa_pair_040719_platoon4_f2_Tesla_Model3.csv",
            "047e90966a43070bf5b23f935802b26412950ddd96215ece569110d448dbce1f",
            1827051,
        ),
        (
            "oa_pair_040719_platoon4_f3_BMW_X5.csv",
            "b7f6b707d8b68d971bc8da42b470b2d6a5c3c31702cd569e2eb671ab6d474ae1",
            1803127,
        ),
        (
            "oa_pair_040719_platoon4_f4_Audi_A6.csv",
            "cf3de8669bb02c52aa5d6c6dee803b1a496d5cfb8d8fdfe4abd744203981ef8c",
            1789801,
        ),
        (
            "oa_pair_040719_platoon4_f5_Mercedes_AClass.csv",
            "99fa4b473ea15fae80d7aff289c0dc8dc751a765a07e548fed2c1ec9f97c2560",
            1795472,
        ),
        (
            "oa_pair_040719_platoon7_f2_Tesla_Model3.csv",
            "ce18ad2fdff7ae508ebbfa363ba6c3d4d67fecd2b6ffd2146748e23fc19fe0f4",
            1366862,
        ),
        (
            "oa_pair_040719_platoon7_f3_BMW_X5.csv",
            "9d689475ef964f6912a635682b0064b1e673c6d0837158b041da3370a1cfd3f9",
            1355247,
        ),
        (
            "oa_pair_040719_platoon7_f4_Audi_A6.csv",
            "72428cab8b65b1c43294c03f9047b31ad3304e49f2c80b8efb9eb74736c881da",
            1346489,
        ),
        (
            "oa_pair_040719_platoon7_f5_Mercedes_AClass.csv",
            "b5cf2b13c730f7491224d9173bf564a8cdf65e7fe913a9d4ac5588539070ce0d",
            1347559,
        ),
    ),
    "ngsim_i80_cf_pairs": (
        ("extraction_config.json", "ea649c9bd8eab84fb635a2714c32ddd71e53fcdb8f385e1e28ba721404bf731c", 861),
        ("manifest.csv", "a6e9681fd077204bde7b91659e7183a9967e92ae184939a1294553ce9e45ef14", 42292),
        (
            _ngsim_pair("test", "0400pm-0415pm", 1542, 1544, 4),
            "7f43f938980511f36f9f9a56d75e191ce9e588b86057ae29ee6cb6a64f703b74",
            72581,
        ),
        (
            _ngsim_pair("test", "0400pm-0415pm", 2358, 2352, 14),
            "4721bc9854882b245d84750ce9a9f675d377bef2bc97627ae9b60ea4aa663fe9",
            66720,
        ),
        (
            _ngsim_pair("test", "0400pm-0415pm", 280, 269, 7),
            "ffdb2aa8204c653513339cb105dcdfacd833804b1e627acfb5cc7fd488451d85",
            70298,
        ),
        (
            _ngsim_pair("test", "0400pm-0415pm", 2824, 2814, 6),
            "67a1c405e79fc8ba50faff91c92e2024ff999cbd0bcb2025977e55c37a7aa024",
            90062,
        ),
        (
            _ngsim_pair("test", "0400pm-0415pm", 2853, 2842, 3),
            "814ed58b9f696866b958bda2d95a85f9ca5542be6969ca2f571662bcb32d2b63",
            94651,
        ),
        (
            _ngsim_pair("test", "0400pm-0415pm", 695, 694, 11),
            "39f2175eb304c277d929df4cafc9e28b53a3b5b535294fa5f9acb91c354854d6",
            76203,
        ),
        (
            _ngsim_pair("test", "0500pm-0515pm", 1097, 1092, 1),
            "bb6db5d0eaf1343bab746b3e6fdbf5827cc44f12ac07365e74e5c0da8d36ea2b",
            116867,
        ),
        (
            _ngsim_pair("test", "0500pm-0515pm", 1488, 1484, 17),
            "2427f7a529af1d45f461439786acad6cc5db7e112fc585473295fda0e2dc75c2",
            108196,
        ),
        (
            _ngsim_pair("test", "0500pm-0515pm", 1542, 1536, 5),
            "ab95aa23d3b63bca2a83eccd6a56cdc25813be16017fbdbfef48708a8a08d553",
            112374,
        ),
        (
            _ngsim_pair("test", "0500pm-0515pm", 1610, 1604, 20),
            "df8c47e5255b0b43431b83d8d9e5db3e501f1088292133376923f7fe17d25a0b",
            111648,
        ),
        (
            _ngsim_pair("test", "0500pm-0515pm", 1755, 1733, 10),
            "a5f56bc82e14bcbcb20c2d8367c26d2e7a4b142ca321f3f910587c96f85e63b6",
            98066,
        ),
        (
            _ngsim_pair("test", "0515pm-0530pm", 1097, 1089, 2),
            "05143d7d2e9a7993bcbd9ae1e00b88dd7f140d773b2640937384706f133705d9",
            122298,
        ),
        (
            _ngsim_pair("test", "0515pm-0530pm", 1242, 1229, 16),
            "c7a77964c182b6f3b1a7051a2b2f63a59f8928441a1352f55a6e661e74f2a48a",
            78179,
        ),
        (
            _ngsim_pair("test", "0515pm-0530pm", 1402, 1394, 13),
            "432a8a5f072c4bb202b81765268aef2b95435d528df1f2eeb585998d9f0dc320",
            96801,
        ),
        (
            _ngsim_pair("test", "0515pm-0530pm", 1488, 1483, 18),
            "5dba05b041f3f0101898a2d0077593d7b579d64287fe75c50d4b20361071a024",
            77067,
        ),
        (
            _ngsim_pair("test", "0515pm-0530pm", 280, 276, 8),
            "5d4a89366c8cfab76479bb77f2588a32faa1af30b922d69444d3089f740da204",
            110868,
        ),
        (
            _ngsim_pair("test", "0515pm-0530pm", 403, 391, 12),
            "1fc738bda03a53155636b3f3a40da387ab153b89d9e9fb7c5fd5e70e91212272",
            74345,
        ),
        (
            _ngsim_pair("test", "0515pm-0530pm", 58, 48, 19),
            "1c8be25bc5aef7805faaa565b70e4f5585aad0dee2ebcdd24544279effcb73a1",
            86388,
        ),
        (
            _ngsim_pair("test", "0515pm-0530pm", 696, 685, 15),
            "cf91aeb9afdaa009bdbfdd9bd63a9271f6c51f1dd4be3dea8cb71e5d9727d0d1",
            99186,
        ),
        (
            _ngsim_pair("test", "0515pm-0530pm", 874, 868, 9),
            "c1a0c762624be2bab4c6172ec66874a613d6592e0341ce75d9601062713413ca",
            121679,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1032, 1025, 46),
            "6aa7a384770a09e5774cac10bf3893251a47f9466fb44b7e78e0cc18eb0b35d4",
            64491,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 103, 89, 22),
            "3587bcf743c6e00363f89733a8618c52d32969db05d3fe779cd53a0f5eafa7b7",
            78435,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1126, 1122, 24),
            "edd625aa2fd519f4dbb0f1848735337ebc9d6d2ee1fb60d3164e413964b8fb8b",
            77346,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1157, 1149, 19),
            "fb9178b160a7b0df3fa31976a73334d964dc4f0eb5957276017ef4f797b7c61e",
            71374,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1158, 1150, 68),
            "dbb95391748443a3f941d919a06cece69531975fa158f71621cd1acd915417e6",
            65855,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1167, 1161, 62),
            "ba7ea2bfa3848ade9c2577122b829774489f2fa200a8809d0ec5cffbce20def9",
            66374,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1198, 1192, 48),
            "ede6e13509d440a22f40fb383bddaf4ae41936c5cde68e63b207273a24915ddb",
            64183,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1314, 1309, 60),
            "8dc59d9c6aadfd0a2832c812c20c6c403a809555628086192a181277da3780fe",
            76220,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1367, 1358, 39),
            "a5317044886c059cbe5daf8b6afd60da1a21ecc7bef2d43fccd47e562e34bccf",
            81433,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 13, 15, 35),
            "c4bf1cf8f4a987918105e7beac4404a935000d8dab7ee4f973328ec9641f2700",
            104262,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1437, 1429, 37),
            "855e85a0cde405668ff7130b4881e4cac1ef8bb2fedb1441ac4c9e2f6225f7ff",
            67506,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1525, 1521, 29),
            "fad3552f2551f35804ffc99d321c3777a93b40e7764fc101fb18fffe0b733a01",
            66885,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1585, 1577, 41),
            "47cd4683aed2527d8faf868a335bbdbd3d0d1db33d0d7259f358f11aa06c7834",
            70420,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1779, 1764, 52),
            "6707f51f0b24740efef2c9b565cf79b74e491716664d97f8ca4e8c769bb7e771",
            82634,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1819, 1815, 57),
            "517920e9e729ebd47784db2e415fd522aa6554457cdcb03977b78f2fd23be20e",
            74631,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1911, 1908, 54),
            "31e72d207587845023e29e99d315bc4a586e8747f80d7c8352a5a7c78c782033",
            63404,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 1954, 1914, 94),
            "80486452e301aa22e69b2108eb02d538d75d81ba2e6a4e249c7d2bee9f66a690",
            82477,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2013, 1965, 88),
            "0aa71b09166dc9798f002db32e8fbc4ac9c34a94e986ae7de1ab227e76eecde7",
            112917,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2045, 1995, 49),
            "4b0ab34d0bdd93a22c0ccfea5de042a2184021c613a50ed5fc36c7a58a7a70da",
            115499,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2118, 2107, 7),
            "0bc602657e42b42c3e74b733799f1bb311562b221aefd734b48c1478f7922afc",
            81979,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2122, 2113, 31),
            "3a2f780bbb8614508c155f66e1f64a95d37aaac42afba6de7facb2c6d67106c5",
            86730,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2128, 2122, 23),
            "c8462373a81756f82dbd374ae81925ab95f5a5a6e5fc24eb077a30db00650b3d",
            83334,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2132, 2128, 79),
            "42e00f0d29832193742ff2db1a85c96c63367cf265bf5768695de07497d07885",
            85659,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2257, 2252, 13),
            "3e1d863baa7b146964c22aaeee9b77dac8cea0ca8ad682f525e548ca1e786e7b",
            71609,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2308, 2301, 6),
            "f480e1880b06edde31ce60979a216aa5d53a3f746f2cc8a6a834d2b6b35ab7c7",
            81709,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2394, 2384, 32),
            "dd3e2e0828f19c5ebdbdbf23a55150a0d9ddeaa572ea88698991a2ddad6d229d",
            62831,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2408, 2417, 67),
            "b0a771c1eeac451a54c2573ab029946a6fa2a959a7a8e169a9febd225d1ce5f4",
            95644,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2411, 2405, 97),
            "6c937423c39a1dcfeef7357025cc33734461a875182d453f7b40459e1d59e35d",
            92770,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 2774, 2775, 8),
            "2308af43ea8d61e9783635c69cae4945308fda5c553f80852b666c30b40b413c",
            74220,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 293, 282, 66),
            "6ce046bb98ee8671d82436daa55b1f24305457826e3de2b50c15549dbd0b926c",
            77723,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 396, 392, 26),
            "edcb15356015c48602028cb55e6c84735b132df88071753b7864a933cecbc3f6",
            68115,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 459, 448, 43),
            "1fb83ae85c07c03963aac9f471cb884b8151ffc7126ff23cd209fa7ffde755bf",
            80940,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 469, 459, 89),
            "806aa344e1339a2e64e27472d48bd76408373485eb308dea2b575abad9449d88",
            79742,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 479, 470, 17),
            "3d9a20efb56708a5c7aa578ef95d1ac50b185deb1ec76b983ea1bf3f8344218d",
            70222,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 829, 818, 83),
            "f3d40dbff6c67948a260a8ba0f5b4af4afaef5c4ecf8cc399c7cbc019f8aae54",
            76942,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 868, 857, 71),
            "67d2611421712ad250823964b486c59755313cf38a991619be092f826d5d10b5",
            71071,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 889, 876, 75),
            "a04a81d2cb33bb1dfa63f683ba90a080b39f0788916dbb3fa6a91bc23589c2ce",
            69946,
        ),
        (
            _ngsim_pair("train", "0400pm-0415pm", 903, 875, 4),
            "31affd4cd2308d7d94cf3ccc79d5779b1253966fd858d91b6fc92b0dc33ddaa9",
            72866,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1032, 1020, 47),
            "13e2c8649796c4cf9745575d7393ed6468d022bf0b3e9298ee2dc36fee1dedd7",
            62368,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1061, 1056, 95),
            "47494c87f4370f3c75d82e12178b98e662cc637bbfff600e1cd94a6f6d5d84c4",
            110579,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1115, 1108, 12),
            "3ccf436cdb5121ea992fa27edc9f3838f7ab08eff979dfe5fac59a2c77182ee6",
            109196,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1158, 1156, 69),
            "874b9a349b63d0bea05da1c2c2129e900901aa1f2b7b47c4f34326549a8c3cca",
            63661,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1278, 1267, 98),
            "c4a464164c61f58c523198ae735a472725d2991dc53119b3f1c0eb837e3d0cad",
            117895,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1314, 1311, 61),
            "56ba19945f400cd8f16eea80fe1bcba8c709a2edad6f470ef0cd59be0ae9f844",
            135294,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1325, 1320, 63),
            "eec204c62a48771751292be84e8e116daa413ff2adcc7d8b9ee1dae80fe37a11",
            68723,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1329, 1323, 18),
            "4dc5d5d0cdeeeebbfe1d2c4da99438c4d36d797596976ef4b4465146b1636004",
            76450,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1367, 1358, 40),
            "221ec71591982e1c72d2471deb30c61450a1c08176267b7effc17d11ec8975ac",
            66153,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1380, 1376, 91),
            "4aee01425bb8a0e2c2ba73e70cc93bd0e15a008d2f50657e9865395718c82f9c",
            63462,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1423, 1414, 73),
            "62187b9a851febbb87ee7fd3dfc82c36bef3d1e241c9729b1db56639b231d589",
            74176,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1429, 1420, 64),
            "4b2e0b7997c47228abbb79032b5b3e61419d9163cd8262e85848177c86441251",
            102282,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1437, 1434, 38),
            "7f817616c85b8548f774ca9d0e7e292ed58f598b87b99b5150b47ed4a70da976",
            91497,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1480, 1466, 82),
            "73d4db08562d5edf54034e06fe83f93aa04b8b64854ac4d0ede957aebfdd0730",
            84982,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1525, 1520, 30),
            "77f83a56fb12d94421f05a14495172de1db2d5cf2f58e113f92568944c924e04",
            89819,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1574, 1566, 80),
            "4988380da94164249706d526c0aa07fda9700493910d4d46df6c36de984b1fa8",
            75432,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1585, 1581, 42),
            "3e1ca38533d6be234e784ff4e6ef46123ac095d98b804aca42dc7c6c25c5033a",
            67411,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1839, 1830, 74),
            "2047871e434ed701ee8bcff38dea1b25d2008aa28144861b3720d1fa64400fb8",
            63413,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1911, 1905, 55),
            "c5989f6c3e37aaac3e03e1b114778ef3676772ad5a676307eb02d1967b1fd5ba",
            192499,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 1972, 1945, 25),
            "1200e5c6c8ab523b617cddec6891eb4bd4fa8a149d778b09ece570e61619fa88",
            82200,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 2001, 1990, 33),
            "aaf6c9af6525812a92b8896fbaff6db51f5bf40d29be86ab7eca0a64fdb34590",
            167791,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 2045, 2044, 50),
            "c69330844ea9567d57a5e56332faa2ce392ad4e5e24794b564cbb1902fc25e9f",
            178594,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 396, 397, 27),
            "683c2594a4e3366a77bb577aabd184fb2cd76f767421c4d7f787cdfd8b46024a",
            73469,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 459, 453, 44),
            "5eaff8e7ca3f7f511e3bb17e42c7c24d3af15cb736fbfc7c0883cf183f5c1dff",
            80950,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 610, 604, 86),
            "b24c9fd710de85e16531c21195ec34b86bad31e33497125f2178be21810fad18",
            80392,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 711, 701, 36),
            "10d3ffa5ec5a52b6f7c7d98ee879914231b4b48b55ca7ca5c4e1f551feefcde9",
            64715,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 755, 751, 1),
            "c7b914e0e4300ed0eae5f58d37526b465fd31d7295d2f6f78b294b865a4d4691",
            92981,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 829, 822, 84),
            "81462ef58cdc6eb8bc2801daab9c08221aeb1712d83118170d1d3f3f5c388f77",
            87055,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 844, 837, 10),
            "63d04978c8f333a3dde052bcaaaa1e8e61a629748508391f727af86701962b2f",
            64630,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 846, 835, 90),
            "d791aba7180dc61dbe7bfcd012184d7d9ae510adc0c62fd50bf2e0efb98c23ce",
            86042,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 882, 876, 15),
            "96330375a0290fea243d84782beb8abb68b33a4eb06f3409167f970b2f6b2762",
            64038,
        ),
        (
            _ngsim_pair("train", "0500pm-0515pm", 929, 916, 14),
            "29b2ab4862cd9f3424765e6d3b7aeded0d6345b84f7d8f124a0195f563b801cc",
            84010,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 1061, 1042, 96),
            "87167531c418f9016f87887064a4ac3f6a2ec6cee279dd31148a1273ea58a172",
            93898,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 1157, 1150, 20),
            "b6bad0dc13b256e824e0d48288adcb1d7d121800b8fb7e1d1c76ca4a94cc6a19",
            75117,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 1215, 1208, 51),
            "67d7515aa2487050b690a4d8e79946c038d8e5dea64534713ed7298caeed3726",
            79766,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 1278, 1273, 99),
            "fc3f3e7a1aa3e0db8faf450eb9fd9ce9bb59e9ffc9e7e20feff2726a8d8c355f",
            68343,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 1380, 1366, 92),
            "d4edae15945c118a2eb441d9c754e58e1126ceb4c1149571d622be6101ffec31",
            99473,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 1416, 1409, 21),
            "c25fa3909080f1794c00ec2fe0b296d067bb9b845f2ba5ce1ed942ce9aacc5d4",
            103153,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 1429, 1423, 65),
            "1e23a0a41412f33d05b054d8281f713170832e4aa1b9fd6ba17330c6df838de0",
            75206,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 1551, 1546, 78),
            "8527b9fc78b0708b369fdeecdccad58f2011f5518b9d16b164b1d9a9d80c1dad",
            149962,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 1574, 1565, 81),
            "ad3c4463fe51e0563966492dd31375e605e0fc51ccd55d267dd1d79214e0fd8b",
            189959,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 198, 180, 93),
            "d3d640263a265e3d25c305cd5a841b6e4d11345e9ce0b55d32abfc295f19e3dd",
            79840,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 210, 194, 70),
            "abd856f431f76b53ddfd40fb7b16ae1b5098dc3162d82e812d4e375efab6bad3",
            95597,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 252, 265, 2),
            "6a5c72c6839fec3ea685ab42ee75b8cdfa8a31d774438885d6318ad97a4e5db1",
            104786,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 262, 252, 53),
            "831836abfbc85486e0e15db571907ebad4c1cadd6bad9042507a7bfb2b1314c6",
            103457,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 309, 302, 85),
            "b81610f0c515deaa96cb651248bc8c287b6e45f4e8a586c62f376f2e64e9ce95",
            67596,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 317, 301, 59),
            "fa3a0053c2c02910728b5ad2de4760371a2256f07ad15f1f09032b6a065f2732",
            82744,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 396, 387, 28),
            "94f02374d00e65a51ebcf0b7f44eae6eb465cf9e5ec0cf1720f1c01fb5ccdb0d",
            74906,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 443, 415, 100),
            "f80eb13a3e0d734ec6923326671ea9482ecab86d68ebe9c037853d0bb19e8217",
            72704,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 459, 454, 45),
            "07871e5b6a3fa267c1c4c433422fb01ff2ef87f34b75f5ca2aa938cc64229ea3",
            67685,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 461, 453, 58),
            "963378c78cfe09e928f543f7ba89723529050815b0c8f5188972b86169bac2d2",
            93986,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 493, 484, 77),
            "c764d6a457eb946afcbdec73a17c0be83d775ff41c7480bdaa1c8ef4f18fe365",
            67661,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 582, 573, 16),
            "d86f831b7671369137f38a63492a30506afb22b221992d3d6bb73db7622b9ce5",
            68202,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 610, 604, 87),
            "faf48768f900204055751c88efa43bcdb782c0265c612a4dfefe1a9c15e08475",
            66174,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 620, 610, 3),
            "b96071316699c69ebdba543cc2e40e6fc2d248a6dc904b24514ae97c1d91ada4",
            70442,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 69, 59, 9),
            "444bc2d6be4e9579a382002e8988505c7db0d0b7fc9fa6ca973cb74ffcf3b652",
            87077,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 779, 769, 34),
            "20d7be904e3185def288c81fbb1fdc5b8cb9969efabd1eb48bf18a6768c85b21",
            88932,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 844, 836, 11),
            "8dbedc2229e55dce0e1f0d6c7636115453d166ac587e5296d33a09659fbad55a",
            99731,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 865, 857, 56),
            "bd7f1455ce3d5c0193ce3df819c63e6158e40cf8aaca89e6db246ef866743685",
            118427,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 868, 856, 72),
            "68223f86215ad4ca68ba8223b6764c666fe53d8159c69fadc60aed8a6f786b3f",
            117324,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 889, 880, 76),
            "48b725b6fd7e0f6b20557416ecd925c5820b370546cd4346ef76c5f370c3bc9a",
            113721,
        ),
        (
            _ngsim_pair("train", "0515pm-0530pm", 903, 898, 5),
            "c7b468e099663ec8c710a16bf7e17ea02893630738aba5ee8f5f627730e434fa",
            113955,
        ),
    ),
    "cats_acc_tampa": (
        ("Q&A", "47336844e49e15d8b031caa634f4c130c01b535ec0191b9adc85acdb92653a03", 573),
        (
            "test0501/Experiment plan new.xlsx",
            "69a092e298edadeae137d18e27803daf97d1d585a4e7427dd1c9b21914322561",
            10916,
        ),
        ("test0501/Following vehicle.xlsx", "c0e84a07e6f86a83113a7e917d66375bcec36f405e4df1db1b2f981646294b96", 144476),
        ("test0501/Leading vehicle.xlsx", "8d3cee4661ef77338077e34e28c476755be26aae2a8243911009c8a5591909fc", 138440),
        ("test1118/test description", "f1f573623ec6d8c99d2435a9224928bb6f37ceb511f03c7fd9d7e35f68b64933", 319),
        ("test1118/test1.xlsx", "4b012d8d7a1c47a696dc699c911aa2fc1983753e0b411e4c4375a4370be3edd8", 335416),
        ("test1118/test2.xlsx", "dbd615ba5e8e6791776c083cd673c8d01a055a787aec0eb427fc0e7c8e3ab4b5", 370144),
        ("test1118/test3.xlsx", "2258a9d73366f95362df209241f55c1771f3a1216f0dfc8bb4a3cff17be33942", 448004),
        ("test1118/test4.xlsx", "aad591fd3bc5092048df2f4f00e84923b5624a84aaa6bfaa90c50a8aeb20c148", 394340),
        ("test1118/test5.xlsx", "8a1b1a32bee9b45f54b000eed92195c78f9a75d02c983a31fdb8f69345f25c08", 1622372),
        ("test1124/test description", "e90b6b1b08454fb6fefc9ace48d8ab5afd63fe43c17c8bdf236f25d949867c02", 450),
        ("test1124/test1.xlsx", "2508ceb563cd6444ccffdcbf627f60be699c496d163539f8946d6c9917c68a5b", 834589),
        ("test1124/test10.xlsx", "c1c8a7799c2f1deeafa7199b66bbd850fb3a8512580497248208ab175a5093f0", 838242),
        ("test1124/test2.xlsx", "90e5cc310992e9857dbd9d1272ce2841b0151ddeeff73a85d877b1b3897bcea1", 670124),
        ("test1124/test3.xlsx", "1e91777aff313c830b76e6854f0b78ecb5b9ee8ea0c92fd9038e2a00f78e6c3b", 742152),
        ("test1124/test4.xlsx", "9c63056ec5af8aa078bbb5e41e5b87605bc4f6ee677f7276bff3185a3adec5f2", 577351),
        ("test1124/test5.xlsx", "4e6a3a8d78cd831cfeb1616c56eaf3f0636c0ac4eb9074ed0655a10305411b93", 643577),
        ("test1124/test6.xlsx", "9dfd170c9155fbf4381642e54681bc36883f26a73b554b476f72fe51b91f559a", 673549),
        ("test1124/test7.xlsx", "85e09ec86ed68d3b6a9fcc512e018f36aa2065dd46f502215103ae29f34ed84c", 822454),
        ("test1124/test8.xlsx", "6c2c0fd54ad65b52d3865956e4b180090468c65477b389e654e5ad7f4e80940d", 789167),
        ("test1124/test9.xlsx", "af8f2c75942ff591e24765217b1be50d4cd829d77cc58a3199ecaea5843b89f6", 820444),
    ),
    "ring_stern2018_arizona_expA": (
        ("Vehicle_10_Experiment_A.csv", "fcbe35dd9d73e7eb31b9d4094415f0d652f9763a7b6ddb07163f0ac473f42c05", 1248770),
        ("Vehicle_11_Experiment_A.csv", "050768b2a11d13cb547f7ff5146ed2753d91691a7eb32069520732efc873f9cd", 1248949),
        ("Vehicle_12_Experiment_A.csv", "39cad8ac481ab4f11d5779bf2e42f9d51beff6c9efe306937b811abbd2726c0b", 1249236),
        ("Vehicle_13_Experiment_A.csv", "071faf27beb91a9ecb730156d80bf3fd7903d62cbbba99da4637379d6c5a9db6", 1249312),
        ("Vehicle_14_Experiment_A.csv", "444de3c64f3e96468cf7ebb187947db0a6b51a7412f61fd32f050953faadb11c", 1249543),
        ("Vehicle_15_Experiment_A.csv", "d5e5cdfd0878b9b9e158a9d78f94e2de32af7d1d1b4026aa1bfb6eaf9476d19b", 1249717),
        ("Vehicle_16_Experiment_A.csv", "e4a79cd27bf50f93540d536d2d64a81056711ec23b51072848e2aabda8336c30", 1249726),
        ("Vehicle_17_Experiment_A.csv", "948dd1ba9f1ca5582e32b1362d230ea86b6d669671be813de7147e7136c0e367", 1250076),
        ("Vehicle_18_Experiment_A.csv", "c43fd3bcd44ec6e1ab1136f4555e6bc9fc64eb5c3b2d018a8682f6388001c99b", 1249985),
        ("Vehicle_19_Experiment_A.csv", "6446ff9427cfcb240856c0aea7d405781bbae5ff12d2c2ce6a046a41b38d216e", 1250175),
        ("Vehicle_1_Experiment_A.csv", "6fee554746dd2b91a4a2223ab51cce93692908beaca67ae1de645c1b96af1907", 1250570),
        ("Vehicle_20_Experiment_A.csv", "e4aecb30be53c447b334ac34f5dbe335ab14ca6b99f95a8893e308f354e3f3b7", 1250198),
        ("Vehicle_2_Experiment_A.csv", "6ff6b4eb516f716deb30337a2f7a0e2b7633edd2f906a64c6332cd51fc764fcb", 1250581),
        ("Vehicle_3_Experiment_A.csv", "f25e90b11be4bc3160387169170248aa0ca320ebc60bde5fde8c0aaed16446e8", 1250780),
        ("Vehicle_4_Experiment_A.csv", "7169eb9bc8de122a95d07c51d69f6d828c937613d6748765a451e7b18f7d501a", 1250902),
        ("Vehicle_5_Experiment_A.csv", "eb29ebaee391a7cae8258fa94b5f8cf81a63c9902c3956ea3f91e82c26fb291d", 1250948),
        ("Vehicle_6_Experiment_A.csv", "c663080ddd1de85b978e94e8478a38933b6557741cbb1df1e35eb4e355334f57", 1251137),
        ("Vehicle_7_Experiment_A.csv", "ff08a84985cf320b22969702b842d65686ac3f2d2bdff77e81190e6b1f1b2dc1", 1251172),
        ("Vehicle_8_Experiment_A.csv", "07ba31666ce57a5730d14f576da4487b3f988d6eecb60ef04802efeb5a1b7366", 1260963),
        ("Vehicle_9_Experiment_A.csv", "715be53c8e0f8f9072ac5f9e71daaf05e4bb5fb34e5ce14ea834386bdd44cc36", 1248608),
    ),
    "ngsim_i80_coifman_li_2017": (
        ("CoifmanAndLi2017.mat", "e20e75332ed60b46a1e6b96cbd6171bce2be4602b382b40058f40f3361268f57", 4099443),
    ),
}
