"""What the tests and the benchmarks (``bench/``) share: core scene builders (``scenes``, the
hall family ``hall``), the Cycles reference bake (``cycles_ref``), its cached comparison with
our bake (``cycles_compare``) and the Blender lights' units from Cycles' sources
(``light_units``). The benchmarks import it as ``radiosity_baker.tests.support``."""
