"""ModelConfig: the `dice_config` JSON of a weights file (core/model/model.cpp, ModelConfig).

Field order, defaults, ranges and error wording follow the C++ `from_json_text`, so a config
either side refuses is refused by the other, naming the field.
"""
import json
import math
from dataclasses import dataclass, field, fields, replace

INF = math.inf

# The residual scorer's endpoint-density bandwidths as fractions of scorer_scale, and its count
# of per-candidate scalars (C++: kScorerDensityBandwidths, kScorerScalarFeatures).
SCORER_DENSITY_BANDWIDTHS = (0.1, 0.2, 0.4)
SCORER_SCALAR_FEATURES = 2 + len(SCORER_DENSITY_BANDWIDTHS) + 3


# The most parameters a config may ask for (C++: kMaxModelParameters, 1 GiB of float32): each
# field's range alone still allows terabytes (six widths up to 65 536, 1000 layers), so their
# product is checked before any tensor is sized by it.
MAX_MODEL_PARAMETERS = 1 << 28

# Fields whose value sizes tensors, with their smallest allowed value (largest_size_field).
_SIZE_FIELDS = (("d_context", 1), ("enc_ffn", 1), ("enc_temporal_layers", 0), ("d_model", 1),
                ("ffn", 1), ("layers", 0), ("head_widths", [1, 1]), ("scorer_d", 1),
                ("scorer_ffn", 1), ("T_p", 1), ("T_f", 1))


class ConfigError(ValueError):
    pass


@dataclass
class ModelConfig:
    name: str = "dice"
    T_p: int = 8
    T_f: int = 12
    dt: float = 0.4
    data_scale: float = 1.0
    neighbour_radius: float = 10.0
    d_context: int = 128
    enc_heads: int = 4
    enc_ffn: int = 512
    enc_temporal_layers: int = 2
    use_map: bool = False
    d_model: int = 128
    heads: int = 4
    ffn: int = 512
    layers: int = 5
    head_widths: list = field(default_factory=lambda: [64, 32])
    scorer_d: int = 128
    scorer_heads: int = 4
    scorer_ffn: int = 512
    scorer_scale: float = 5.0
    # Not in the paper: the scorer's rows also carry each candidate's offset from the mean of
    # the M candidates (docs/model.md). Written only when true, as the C++ does.
    scorer_offsets: bool = False
    # "paper" (eq. 9) or "residual" (docs/model.md); written only when not "paper".
    scorer_design: str = "paper"
    H: int = 200
    beta_1: float = 1e-4
    beta_H: float = 0.05
    dropout: float = 0.1
    # `lambda` in the JSON (a Python keyword)
    lam: float = 1.5
    tau: float = 1.0

    @staticmethod
    def paper():
        return ModelConfig()

    @staticmethod
    def tiny():
        return ModelConfig(name="dice-tiny", d_context=32, enc_heads=2, enc_ffn=64,
                           enc_temporal_layers=1, d_model=32, heads=2, ffn=64, layers=2,
                           head_widths=[16, 8], scorer_d=32, scorer_heads=2, scorer_ffn=64)

    def scorer_input_width(self):
        if self.scorer_design == "residual":
            return 6 * self.T_f + SCORER_SCALAR_FEATURES + self.d_context
        return (4 if self.scorer_offsets else 2) * self.T_f + self.d_context

    def copy(self, **changes):
        return replace(self, head_widths=list(self.head_widths), **changes)

    def param_count(self):
        """The number of values in the tensors of `DiceNet(self)`, from the sizes alone (nothing
        is allocated): the same shapes as model.py's modules and the C++ `param_specs`."""
        def linear(i, o, bias=True):
            return i * o + (o if bias else 0)

        def norm(d):
            return 2 * d

        def block(d, ffn):  # pre-LN block or nn.TransformerEncoderLayer: the same tensors
            return 2 * norm(d) + linear(d, 3 * d) + linear(d, d) + linear(d, ffn) + linear(ffn, d)

        def two_input(d):
            return 2 * linear(2, d) + norm(d) + linear(d, d) + norm(d)

        def csl(i, o, ctx):
            return linear(i, o) + linear(ctx, o) + linear(ctx, o, bias=False)

        dc, dm, ds = self.d_context, self.d_model, self.scorer_d
        encoder = (linear(2, dc) + norm(dc) + linear(dc, dc) + norm(dc) + two_input(dc)
                   + block(dc, self.enc_ffn) + dc + (self.T_p + 1) * dc
                   + self.enc_temporal_layers * block(dc, self.enc_ffn) + norm(dc))
        if self.use_map:
            encoder += two_input(dc) + block(dc, self.enc_ffn)
        ctx = 3 + dc
        w0, w1 = self.head_widths
        denoiser = (csl(2, dm, ctx) + self.layers * block(dm, self.ffn) + csl(dm, w0, ctx)
                    + csl(w0, w1, ctx) + csl(w1, 2, ctx))
        width = self.scorer_input_width()
        if self.scorer_design == "residual":
            scorer = linear(width, ds) + block(ds, self.scorer_ffn) + norm(ds) + linear(ds, 1)
        else:
            scorer = (3 * linear(width, ds) + linear(ds, ds) + linear(ds, self.scorer_ffn)
                      + linear(self.scorer_ffn, ds) + linear(ds, 1))
        return encoder + denoiser + scorer

    def largest_size_field(self):
        """The size field whose smallest value would remove the most elements."""
        def without(name, smallest):
            changes = {"head_widths": list(self.head_widths)}
            changes[name] = list(smallest) if isinstance(smallest, list) else smallest
            return replace(self, **changes).param_count()

        return min(_SIZE_FIELDS, key=lambda f: without(*f))[0]

    # ---- JSON

    def to_json_text(self):
        """The layout of nlohmann's dump(2) of the C++ ordered_json (so C++ and Python agree)."""
        lines = []
        for key, value in self._ordered_items():
            if isinstance(value, list):
                inner = ",\n".join("    " + _number(v) for v in value)
                lines.append(f'  "{key}": [\n{inner}\n  ]')
            else:
                lines.append(f'  "{key}": {_value(value)}')
        return "{\n" + ",\n".join(lines) + "\n}"

    def _ordered_items(self):
        for f in fields(self):
            key = "lambda" if f.name == "lam" else f.name
            value = getattr(self, f.name)
            if key == "scorer_offsets" and not value:
                continue  # absent = the paper's inputs (older files)
            if key == "scorer_design" and value == "paper":
                continue  # absent = the paper's scorer (older files)
            yield key, value

    @staticmethod
    def from_json_text(text, source):
        try:
            j = json.loads(text)
        except ValueError as e:
            raise ConfigError(f"{source}: model config is not valid JSON ({e})") from None
        except RecursionError:
            raise ConfigError(f"{source}: model config is not valid JSON (nested too deeply)") \
                from None
        if not isinstance(j, dict):
            raise ConfigError(f"{source}: model config must be a JSON object")
        seen = set()

        def get(key):
            seen.add(key)
            if key not in j:
                raise ConfigError(f'{source}: model config lacks field "{key}"')
            return j[key]

        def bad(key, expected):
            raise ConfigError(f'{source}: model config field "{key}" must be {expected} '
                              f"(got {json.dumps(j[key])})")

        def get_int(key, lo, hi=1000000):
            v = get(key)
            if not _is_int(v) or v < lo or v > hi:
                bad(key, f"an integer in [{lo}, {hi}]")
            return v

        def get_real(key, lo, hi, lo_open, hi_open, text_range):
            v = get(key)
            if not _is_number(v):
                bad(key, "a number " + text_range)
            x = float(v)
            if (not math.isfinite(x) or (x <= lo if lo_open else x < lo)
                    or (x >= hi if hi_open else x > hi)):
                bad(key, "a number " + text_range)
            return x

        def get_bool(key):
            v = get(key)
            if not isinstance(v, bool):
                bad(key, "true or false")
            return v

        c = ModelConfig()
        name = get("name")
        if not isinstance(name, str) or not name:
            bad("name", "a non-empty string")
        c.name = name
        c.T_p = get_int("T_p", 1, 1000)
        c.T_f = get_int("T_f", 1, 1000)
        c.dt = get_real("dt", 0, INF, True, True, "> 0")
        c.data_scale = get_real("data_scale", 0, INF, True, True, "> 0")
        c.neighbour_radius = get_real("neighbour_radius", 0, INF, True, True, "> 0")
        c.d_context = get_int("d_context", 1, 65536)
        c.enc_heads = get_int("enc_heads", 1, 1024)
        c.enc_ffn = get_int("enc_ffn", 1, 65536)
        c.enc_temporal_layers = get_int("enc_temporal_layers", 0, 1000)
        c.use_map = get_bool("use_map")
        c.d_model = get_int("d_model", 1, 65536)
        c.heads = get_int("heads", 1, 1024)
        c.ffn = get_int("ffn", 1, 65536)
        c.layers = get_int("layers", 0, 1000)
        hw = get("head_widths")
        if (not isinstance(hw, list) or len(hw) != 2 or not all(_is_int(v) for v in hw)
                or not all(1 <= v <= 1000000 for v in hw)):
            bad("head_widths", "two positive integers (widths of concat3 and concat4)")
        c.head_widths = list(hw)
        c.scorer_d = get_int("scorer_d", 1, 65536)
        c.scorer_heads = get_int("scorer_heads", 1, 1024)
        c.scorer_ffn = get_int("scorer_ffn", 1, 65536)
        c.scorer_scale = get_real("scorer_scale", 0, INF, True, True, "> 0")
        if "scorer_offsets" in j:
            c.scorer_offsets = get_bool("scorer_offsets")
        if "scorer_design" in j:
            v = get("scorer_design")
            if v not in ("paper", "residual"):
                bad("scorer_design", '"paper" or "residual"')
            c.scorer_design = v
            if v == "residual" and c.scorer_offsets:
                raise ConfigError(f'{source}: model config field "scorer_offsets" applies to the '
                                  "paper scorer only (the residual design always reads the "
                                  'offsets); remove it or set scorer_design "paper"')
        c.H = get_int("H", 1, 100000)
        c.beta_1 = get_real("beta_1", 0, 1, True, True, "in (0, 1)")
        c.beta_H = get_real("beta_H", 0, 1, True, True, "in (0, 1)")
        if c.beta_H < c.beta_1:
            bad("beta_H", f"≥ beta_1 ({c.beta_1:f})")
        c.dropout = get_real("dropout", 0, 1, False, True, "in [0, 1)")
        c.lam = get_real("lambda", 0, INF, False, True, "≥ 0")
        c.tau = get_real("tau", 0, INF, True, True, "> 0")
        for width_key, heads_key in (("d_context", "enc_heads"), ("d_model", "heads"),
                                     ("scorer_d", "scorer_heads")):
            if j[width_key] % j[heads_key] != 0:
                raise ConfigError(f'{source}: model config field "{heads_key}" ({j[heads_key]}) '
                                  f'must divide "{width_key}" ({j[width_key]})')
        for key in j:
            if key not in seen:
                raise ConfigError(f'{source}: model config has unknown field "{key}"')
        count = c.param_count()
        if count > MAX_MODEL_PARAMETERS:
            key = c.largest_size_field()
            raise ConfigError(f"{source}: model config asks for {count} parameters, more than the "
                              f"{MAX_MODEL_PARAMETERS} (1 GiB of float32) dice loads; reduce "
                              f'"{key}" ({json.dumps(j[key])}), the field that contributes the '
                              "most")
        return c


def _is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    text = repr(float(v))
    # nlohmann writes integral doubles with ".0" and exponents as e-05 / e+16, as repr does.
    return text


def _value(v):
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    return _number(v)
