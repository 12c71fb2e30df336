"""The configuration: one YAML file, validated by pydantic, every field documented with its default.

A minimal file names the signals; every other section has defaults::

    signals:
      - {name: q, kind: state, dim: 2}
      - {name: dq, kind: state, dim: 2}
      - {name: tau, kind: control, dim: 2, min: -1.0, max: 1.0}
    model: {pb_dim: 2, units: [32, 32, 32, 32, 32, 32, 32, 32], mean_variance: false}
    train: {n_step: 10, n_burn: 5, batch: 64, epochs: 100, lr: 0.001, l_thre: 0.3, seed: 0}

A camera is an image signal, `{name: z, kind: image, size: [64, 64], latent: 16}`: its frames are encoded by the
convolutional autoencoder (section `autoencoder`) into `latent` numbers, and from then on it is a state signal of
dimension `latent` (`Config.states`, `s_dim`, `slices()` include it; its `dim` is its `latent`).

`load_config` refuses an unknown key, a wrong type, a missing signal, a control signal without a range,
`min >= max` or a non-positive size with a `ConfigError` that names the file and the field.
"""

from __future__ import annotations

import difflib
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from dpmpb.errors import ConfigError
from dpmpb.fileio import atomic_write_text

PositiveInt = Annotated[int, Field(gt=0)]
NonNegativeInt = Annotated[int, Field(ge=0)]
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
CLASS_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
"""A condition (class) name: a folder name under DATA/, e.g. `hammer`, `cylinder-L`, `spine+5_ankle-5`."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True, validate_assignment=True)


IMAGE_FIELDS = ("size", "latent", "channels", "camera")
"""The fields that only an image signal takes."""
DEFAULT_CAMERA = "camera"


class Signal(_Section):
    """A named group of dimensions: part of the state `s` or of the control input `u`, or a camera image."""

    name: str
    """Signal name, e.g. `q`; the data columns are `<name>_0 ... <name>_<dim-1>` unless `columns` is given."""
    kind: Literal["state", "control", "image"]
    """`state` (sensed, part of s), `control` (commanded, part of u) or `image` (a camera's frames, part of s as their
    autoencoder latent)."""
    dim: PositiveInt
    """Number of dimensions (an image signal: its `latent`, which it defaults to)."""
    min: float | list[float] | None = None
    """Lower bound of a control signal (one value or one per dimension), in the data's units. Required for control."""
    max: float | list[float] | None = None
    """Upper bound of a control signal (one value or one per dimension), in the data's units. Required for control."""
    columns: list[str] | None = None
    """Explicit column names in the episode files, `dim` of them, replacing `<name>_<i>`."""
    size: list[PositiveInt] | None = None
    """Image signals: `[height, width]` of the frames the autoencoder sees (other sizes on disk are resized)."""
    latent: PositiveInt | None = None
    """Image signals: dimension of the autoencoder's latent z, the signal's dimension in s."""
    channels: Literal[1, 3] | None = None
    """Image signals: 3 (RGB, the default) or 1 (grey)."""
    camera: str | None = None
    """Image signals: the key of the frame in a robot's observation (a Gymnasium dict observation), default
    `camera`."""

    @model_validator(mode="before")
    @classmethod
    def _image_defaults(cls, data: Any) -> Any:
        # An image's dim is its latent: filled in here so that `dim` stays a required positive number for the others.
        if isinstance(data, dict) and data.get("kind") == "image":
            data = dict(data)
            latent = data.get("latent")
            if "dim" not in data:
                data["dim"] = latent if isinstance(latent, int) and not isinstance(latent, bool) and latent > 0 else 1
            data.setdefault("channels", 3)
            data.setdefault("camera", DEFAULT_CAMERA)
        return data

    @field_validator("name")
    @classmethod
    def _identifier(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError(f"signal name {v!r} must start with a letter and hold only letters, digits and '_'")
        return v

    @model_validator(mode="after")
    def _shape(self) -> Signal:
        if self.kind == "image":
            self._check_image()
        else:
            given = [f for f in IMAGE_FIELDS if getattr(self, f) is not None]
            if given:
                what = (
                    "an image is sensed, not commanded: it cannot be a control signal"
                    if self.kind == "control"
                    else "write kind: image for a camera signal"
                )
                raise ValueError(f"signal {self.name!r}: {', '.join(given)} apply to image signals only; {what}")
        if self.columns is not None and len(self.columns) != self.dim:
            raise ValueError(f"signal {self.name!r}: columns lists {len(self.columns)} names but dim is {self.dim}")
        for side in ("min", "max"):
            v = getattr(self, side)
            if isinstance(v, list) and len(v) != self.dim:
                raise ValueError(f"signal {self.name!r}: {side} has {len(v)} values but dim is {self.dim}")
        if self.kind == "control":
            if self.min is None or self.max is None:
                raise ValueError(
                    f"control signal {self.name!r} needs a range: add min: and max: (random motion draws inside it "
                    "and the controller clips to it)"
                )
        if self.min is not None and self.max is not None:
            lo, hi = self.bounds()
            bad = [i for i in range(self.dim) if not lo[i] < hi[i]]
            if bad:
                i = bad[0]
                raise ValueError(f"signal {self.name!r}: min must be < max (dimension {i}: {lo[i]} >= {hi[i]})")
        return self

    def _check_image(self) -> None:
        where = f"image signal {self.name!r}"
        if self.latent is None:
            raise ValueError(f"{where} needs latent: the dimension of its autoencoder's latent z (e.g. 16)")
        if self.dim != self.latent:
            raise ValueError(f"{where}: dim ({self.dim}) must equal latent ({self.latent}); leave dim out")
        if self.size is None or len(self.size) != 2:
            got = "nothing" if self.size is None else f"{len(self.size)} values"
            raise ValueError(f"{where} needs size: [height, width] of its frames in pixels (e.g. [64, 64]), got {got}")
        if min(self.size) < 4:
            raise ValueError(f"{where}: size {self.size} is too small; frames need at least 4 x 4 pixels")
        for field in ("min", "max", "columns"):
            if getattr(self, field) is not None:
                raise ValueError(
                    f"{where}: {field} does not apply to an image (its frames are stored as an array or PNG files, "
                    "SPEC section 11)"
                )
        if not self.camera:
            raise ValueError(f"{where}: camera must name the observation key of its frames (default 'camera')")

    @property
    def is_image(self) -> bool:
        """A camera signal: frames in the episodes, its autoencoder latent in s."""
        return self.kind == "image"

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        """`(H, W, C)` of an image signal's frames after resizing."""
        if self.size is None or self.channels is None:
            raise ConfigError(f"signal {self.name!r} is not an image signal")
        return (self.size[0], self.size[1], self.channels)

    @property
    def column_names(self) -> list[str]:
        """The episode-file columns of this signal, in dimension order."""
        return list(self.columns) if self.columns else [f"{self.name}_{i}" for i in range(self.dim)]

    def bounds(self) -> tuple[list[float], list[float]]:
        """(min, max) per dimension; raises if the signal has no range."""
        if self.min is None or self.max is None:
            raise ConfigError(f"signal {self.name!r} has no range (min/max)")

        def per_dim(v: float | list[float]) -> list[float]:
            return [float(x) for x in v] if isinstance(v, list) else [float(v)] * self.dim

        return per_dim(self.min), per_dim(self.max)


class ModelConfig(_Section):
    """The network: `[N_in, e1, e2, e3, l1, l2, d1, d2, d3, N_out]`, tanh FC, two LSTMs, tanh FC, linear out."""

    pb_dim: PositiveInt = 2
    """Dimension of the parametric bias p (2 to 8 in the paper): a little smaller than the expected changes."""
    units: list[PositiveInt] = Field(default_factory=lambda: [50, 20, 10, 10, 10, 10, 20, 50])
    """Eight hidden sizes `[e1, e2, e3, l1, l2, d1, d2, d3]` (l1, l2 are the LSTMs); default: the Fetch paper's."""
    mean_variance: bool = False
    """Output a mean and a variance per output dimension, trained by Gaussian NLL (stochastic dynamics)."""
    var_min: PositiveFloat = 1e-4
    """Floor on the predicted variance, in normalised units (mean-variance models)."""

    @field_validator("units")
    @classmethod
    def _eight(cls, v: list[int]) -> list[int]:
        if len(v) != 8:
            raise ValueError(f"units must list 8 sizes [e1, e2, e3, l1, l2, d1, d2, d3], got {len(v)}")
        return v


class TrainConfig(_Section):
    """The Network Trainer: Adam on the weights W and the table of p_k jointly."""

    n_step: PositiveInt = 10
    """Expansion steps per window: predicted s is fed back, u comes from the data."""
    n_burn: NonNegativeInt = 5
    """Burn-in steps per window: observed data warms the LSTM state before the expansion."""
    batch: PositiveInt = 64
    """Windows per minibatch."""
    epochs: PositiveInt = 100
    """Passes over all windows of the training episodes."""
    lr: PositiveFloat = 1e-3
    """Adam learning rate of the weights W."""
    pb_lr: PositiveFloat | None = None
    """Adam learning rate of the p_k table (default: 10 x `lr`; set it to `lr` for the paper's single rate). A faster
    PB makes it code the condition rather than the episode (docs/pb.md)."""
    pb_l2: NonNegativeFloat = 0.0
    """Penalty `pb_l2 * mean_k |p_k|^2` added to the loss; keeps PB small so that it cannot memorise episodes."""
    weight_decay: NonNegativeFloat = 0.0
    """Decoupled weight decay on W (AdamW); never applied to PB."""
    dropout: Annotated[float, Field(ge=0, lt=1)] = 0.0
    """Dropout rate on the hidden FC layers during training."""
    grad_clip: PositiveFloat | None = 1.0
    """Clip the global gradient norm to this value (none: no clipping)."""
    burn_loss: bool = False
    """Also score the one-step predictions made during the burn-in."""
    stride: PositiveInt = 1
    """Distance in steps between the starts of consecutive windows."""
    val_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.2
    """Fraction of each class's episodes held out for validation (at least one episode of a class stays in training)."""
    l_thre: PositiveFloat = 0.3
    """Structure selection: a signal is kept in the output when its loss L_n (normalised units) is below this."""
    inferable: Literal["persistence", "threshold"] = "persistence"
    """Structure selection's rule for a control signal. `persistence`: kept when L_n < l_thre and L_n <
    persistence_ratio x the loss of persistence (`u[t+1] = u[t]`) on the same windows, i.e. when the network predicts
    the command clearly better than "it stays as it is" (a random walk of commands is easy to predict, yet no policy
    to learn); `threshold`: the paper's rule, L_n < l_thre alone. State signals always use L_n < l_thre."""
    persistence_ratio: Annotated[float, Field(gt=0, le=1)] = 0.5
    """`inferable: persistence`: a kept control signal's largest L_n relative to its persistence loss (on the
    synthetic robot, learned feedback policies measured 0.21 to 0.39 and a random walk of commands 1.3, where no
    network can beat 0.97; docs/architecture.md)."""
    keep: list[str] = []
    """State signals that structure selection always keeps in the output, whatever their L_n (their L_n is still
    measured and reported). For a signal the task needs as a target (the ZMP of balance): a decision made before
    training, so that a seed at which L_n lands above `l_thre` cannot take the target away."""
    require_targets: bool = False
    """Stop with an error, before the final training, when structure selection leaves out a signal that a term of
    control.objective or online.objective needs (false: a warning)."""
    structure: Literal["auto", "STM", "CTM"] = "auto"
    """`auto`: choose by structure selection; `STM` / `CTM`: skip it and use that output."""
    select_epochs: PositiveInt | None = None
    """Epochs of the structure-selection run (default: `epochs`)."""
    restore_best: bool = False
    """Keep the weights and p_k of the epoch with the lowest validation loss instead of the last epoch's (both in
    structure selection and in the final training; the report says which epoch). The validation loss can rise while
    the training loss still falls (with a variance output, often as the predicted variance shrinks); early weights
    can also miss what only later epochs learn, so check what your task needs (README). Needs validation episodes
    (`val_fraction > 0`)."""
    std_floor: PositiveFloat = 1e-3
    """Normalisation: floor on each dimension's std, relative to the largest std within the same signal."""
    seed: int = 0
    """Seed of the initial weights, the validation split and the minibatch order."""


class ObjectiveTerm(_Section):
    """One term of a control objective h_loss over a named signal of the predicted sequence."""

    term: Literal["target", "minimize", "maximize", "smooth", "variance"]
    """`target`: error to `ref`; `minimize` / `maximize`: the value; `smooth`: change between steps; `variance`:
    predicted variance (mean-variance models)."""
    signal: str
    """Name of a state or control signal."""
    weight: float = 1.0
    """Weight of the term (a negative weight turns minimise into maximise)."""
    dims: list[float] | None = None
    """Per-dimension weights (one per dimension of the signal)."""
    ref: float | list[float] | list[list[float]] | None = None
    """Reference of a `target` term, in the data's units: a value, one per dimension, or a sequence (horizon x dim).
    Omitted: the caller sets it at every step (e.g. the initial state for grasp keeping)."""
    ref_image: str | None = None
    """Reference of a `target` term on an image signal, given as a picture (a PNG path, relative to the working
    directory): encoded by the model's autoencoder into the latent reference."""
    above: float = 1.0
    """Asymmetric weight where the prediction is above the reference (target terms)."""
    below: float = 1.0
    """Asymmetric weight where the prediction is below the reference (target terms)."""
    norm: Literal["l2", "squared"] = "l2"
    """`l2`: the paper's ||.||_2 over the whole term; `squared`: sum of squares."""
    period: PositiveInt | None = None
    """Time mask: count only every `period`-th step of the horizon (shifted each control step)."""
    start: NonNegativeInt = 0
    """First step of the horizon that the term covers; for `smooth`, step 0 is the change from the current value,
    so `start: 1` is the paper's `x[3:T] - x[2:T-1]`."""
    normalized: bool = True
    """Evaluate on normalised values (the network's units); false: in the data's units."""


class OnlineConfig(_Section):
    """The Online PB Updater: MomentumSGD on p alone over windows of a FIFO buffer of recent steps."""

    n_thre: PositiveInt = 20
    """Updates start once the buffer holds this many steps."""
    n_max: PositiveInt = 200
    """Buffer size: the newest `n_max` steps are kept."""
    batch: PositiveInt = 16
    """Windows per update."""
    epochs: PositiveInt = 3
    """Gradient steps per new step."""
    lr: PositiveFloat = 0.01
    """MomentumSGD learning rate."""
    momentum: Annotated[float, Field(ge=0, lt=1)] = 0.9
    """MomentumSGD momentum."""
    init: str = "mean"
    """Initial p: `mean` of the trained p_k, `zeros`, or the name of a trained class (its centroid)."""
    n_step: PositiveInt | None = None
    """Expansion steps per window (default: train.n_step)."""
    n_burn: NonNegativeInt | None = None
    """Burn-in steps per window (default: train.n_burn)."""
    objective: list[ObjectiveTerm] = Field(default_factory=list)
    """Extra terms on the model's own rollout (e.g. maximise predicted control velocity for a motion style)."""
    rollout_weight: NonNegativeFloat = 1.0
    """Weight of the prediction-error term of the update loss."""
    fit_epochs: PositiveInt = 300
    """Offline PB fitting (`fit-pb`): gradient steps over all windows of the given episodes."""

    @model_validator(mode="after")
    def _sizes(self) -> OnlineConfig:
        if self.n_thre > self.n_max:
            raise ValueError(f"n_thre ({self.n_thre}) must not exceed n_max ({self.n_max})")
        return self


class ControlConfig(_Section):
    """The Controller: forward propagation (CTM) or gradient descent on u over the horizon (STM)."""

    horizon: PositiveInt = 8
    """Control horizon N: expansion steps of the predicted sequence."""
    n_batch: PositiveInt = 4
    """Learning rates tried per epoch: gamma_i = gamma_max * 2**-i, i < n_batch (gamma = 0 is always a candidate)."""
    n_epoch: PositiveInt = 3
    """Gradient epochs per control step."""
    gamma_max: PositiveFloat = 0.1
    """Largest learning rate."""
    normalize_grad: bool = False
    """Use g/|g| instead of g (the hand paper)."""
    restarts: NonNegativeInt = 0
    """Further starts of the optimisation at every step besides the warm start: random sequences in the control
    ranges (two constant pieces, a random switch step), each optimised with the same epochs; the lowest loss wins.
    The search can then leave the warm start's basin (0: the paper's warm start alone). Drawn from `restart_seed`
    and the step count since `Controller.reset`, so a trial repeats exactly."""
    restart_seed: NonNegativeInt = 0
    """Seed of the restarts' draws."""
    objective: list[ObjectiveTerm] = Field(default_factory=list)
    """The task loss h_loss: a sum of terms."""


class AnomalyConfig(_Section):
    """The Anomaly Detector: Mahalanobis distance of the one-step prediction error."""

    per_signal: bool = True
    """Also score every state signal on its own."""
    per_class: bool = False
    """Calibrate each class on its own too, and score a stream with the calibration of its PB's nearest class
    (normal errors differ between conditions); false: the paper's single pooled calibration."""
    sigma: PositiveFloat = 3.0
    """Threshold = mean + sigma * std of d on the calibration data."""
    ridge: NonNegativeFloat = 1e-6
    """Added to the diagonal of Sigma before inversion."""
    threshold: PositiveFloat | None = None
    """A given threshold on d, replacing mean + sigma * std."""


class EnvConfig(_Section):
    """Maps a Gymnasium environment's observation and action vectors onto the signals."""

    observation: dict[str, list[NonNegativeInt]] = Field(default_factory=dict)
    """State signal -> indices into the observation vector, one per dimension."""
    action: dict[str, list[NonNegativeInt]] = Field(default_factory=dict)
    """Control signal -> indices into the action vector, one per dimension."""
    entry: str | None = None
    """Default environment: a registered Gymnasium id or `package.module:callable`."""
    period: PositiveFloat | None = None
    """Control period in seconds (default: the environment's own step)."""
    kwargs: dict[str, Any] = Field(default_factory=dict)
    """Keyword arguments for making the environment (`gymnasium.make(entry, **kwargs)` or the callable's), e.g. a
    Gymnasium MuJoCo robot's `xml_file` or `frame_skip`; `--env-arg KEY=VALUE` adds to them for one command."""


class AutoencoderConfig(_Section):
    """The convolutional autoencoder of the image signals (SPEC section 11), trained by `dpmpb train` first."""

    widths: list[PositiveInt] = Field(default_factory=lambda: [16, 32, 32, 32])
    """Output channels of the encoder's 3x3 stride-2 convolutions (each halves the frame); the decoder mirrors them."""
    epochs: PositiveInt = 20
    """Passes over the training episodes' frames."""
    batch: PositiveInt = 8
    """Frames per minibatch (small batches converged in fewer epochs at the same cost per frame on a CPU)."""
    lr: PositiveFloat = 5e-3
    """Adam learning rate."""
    reuse: str | None = None
    """A model file whose trained autoencoder(s) to reuse instead of training one (`dpmpb train --autoencoder`);
    a path relative to the working directory. Its frame size, channels and latent must match the signal's."""


class RosTopic(_Section):
    """One entry of the topic map: a signal read from (or, for a command, published on) a ROS topic.

    Field syntax per message type: `dpmpb.rosmsg` (and docs/ros.md).
    """

    signal: str
    """The signal this entry gives: a state signal under `ros.state`, a control signal under `ros.command`."""
    topic: str
    """The ROS topic, e.g. `/joint_states`."""
    type: str
    """Message type: `sensor_msgs/JointState`, `std_msgs/Float64MultiArray`, `std_msgs/Float32MultiArray`,
    `std_msgs/Float64`, `geometry_msgs/Twist`, or (for an image signal) `sensor_msgs/Image` /
    `sensor_msgs/CompressedImage`; the ROS 2 form `pkg/msg/Type` is accepted too."""
    field: str | list[str] | None = None
    """The message field(s) holding the values, e.g. `position`, `data`, `linear`, `[linear.x, angular.z]`; default:
    the type's usual one (JointState `position`, arrays `data`, Twist `[linear, angular]`)."""
    index: list[NonNegativeInt] | None = None
    """Which of the field's values, in signal-dimension order (absent: all of them)."""
    names: list[str] | None = None
    """JointState only: the joints by name (looked up in each message's `name` list), instead of `index`."""


class RosConfig(_Section):
    """A live robot on ROS 1, or its logs: which topics give the state signals and take the command."""

    period: PositiveFloat
    """Control period in seconds: the node's loop, and the step of episodes imported from bags."""
    state: list[RosTopic] = Field(default_factory=list)
    """Topics giving the state signals (every state signal exactly once)."""
    command: list[RosTopic] = Field(default_factory=list)
    """Topics taking the control signals (every control signal exactly once): published live, read back from bags."""
    namespace: str = "/dpmpb"
    """Prefix of the node's own topics: `<ns>/pb`, `<ns>/condition`, `<ns>/anomaly`, `<ns>/anomaly/<signal>`,
    `<ns>/prediction/<signal>` (published) and `<ns>/hold` (a class name holds its p, an empty string releases it)."""
    node: str = "dpmpb"
    """The node's name."""
    max_age: PositiveFloat | None = None
    """An observation older than this (s) counts as stale (default: 1.5 periods)."""
    flush_every: PositiveInt = 20
    """The episode file is rewritten (atomically) every this many steps, and at the end."""


class LeRobotFeature(_Section):
    """One signal read from (and exported to) a feature of a LeRobot dataset, e.g. `observation.state`."""

    signal: str
    """The signal: a state signal under `lerobot.state`, a control signal under `lerobot.action`."""
    feature: str
    """The dataset feature (a column of its data files), e.g. `observation.state`, `action`, `observation.velocity`."""
    index: list[NonNegativeInt] | None = None
    """Which of the feature's values, in signal-dimension order (absent: the `dim` values after those of the entries
    before it on the same feature, so signals listed in order fill a feature in order)."""


class LeRobotConfig(_Section):
    """How a LeRobot dataset's vector features map onto the signals (`dpmpb import lerobot`, `dpmpb export lerobot`).

    Absent (or a side left out): the state signals fill `observation.state` and the control signals fill `action`,
    in config order; each image signal's frames are the image feature `observation.images.<its camera>`.
    """

    state: list[LeRobotFeature] | None = None
    """Features giving the state signals (every state signal exactly once)."""
    action: list[LeRobotFeature] | None = None
    """Features giving the control signals (every control signal exactly once)."""
    images: list[LeRobotFeature] | None = None
    """Image features (`dtype: image`, frames stored as PNG/JPEG) giving the image signals, no `index` (absent: each
    image signal from `observation.images.<its camera>`)."""


class Config(_Section):
    """A whole dpmpb configuration."""

    signals: list[Signal]
    """The state and control signals, in the order they form x = (s, u)."""
    model: ModelConfig = Field(default_factory=ModelConfig)
    """Network sizes and output form."""
    train: TrainConfig = Field(default_factory=TrainConfig)
    """Network Trainer and structure selection."""
    online: OnlineConfig = Field(default_factory=OnlineConfig)
    """Online PB Updater and offline PB fitting."""
    control: ControlConfig = Field(default_factory=ControlConfig)
    """Controller and its objective."""
    anomaly: AnomalyConfig = Field(default_factory=AnomalyConfig)
    """Anomaly Detector."""
    env: EnvConfig | None = None
    """Gymnasium environment mapping (for `control`, `collect`)."""
    autoencoder: AutoencoderConfig = Field(default_factory=AutoencoderConfig)
    """Convolutional autoencoder of the image signals (ignored without one)."""
    ros: RosConfig | None = None
    """ROS topic map (for `dpmpb ros ...` and `dpmpb import bag`)."""
    lerobot: LeRobotConfig | None = None
    """LeRobot feature map (for `dpmpb import lerobot`, `dpmpb export lerobot`; default: signals in config order over
    `observation.state` and `action`)."""

    @model_validator(mode="after")
    def _consistent(self) -> Config:
        names = [s.name for s in self.signals]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"signal names must be unique; repeated: {', '.join(dup)}")
        if not any(s.kind in ("state", "image") for s in self.signals):
            raise ValueError("at least one signal must be of kind 'state' (or 'image')")
        if not any(s.kind == "control" for s in self.signals):
            raise ValueError("at least one signal must be of kind 'control'")
        columns = [c for s in self.signals for c in s.column_names]
        dup = sorted({c for c in columns if columns.count(c) > 1})
        if dup:
            raise ValueError(f"two signals read the same column(s): {', '.join(dup)}")
        by_name = {s.name: s for s in self.signals}
        for section, terms in (("control", self.control.objective), ("online", self.online.objective)):
            for i, t in enumerate(terms):
                _check_term(section, i, t, by_name, self.model.mean_variance)
        for name in self.train.keep:
            if name not in names:
                raise ValueError(f"train.keep: unknown signal {name!r}; signals are {', '.join(names)}")
            if by_name[name].kind == "control":
                raise ValueError(
                    f"train.keep: {name!r} is a control signal; keep lists state signals (for a CTM set "
                    "train.structure: CTM)"
                )
        if self.online.init not in ("mean", "zeros") and not CLASS_NAME.match(self.online.init):
            raise ValueError(f"online.init must be 'mean', 'zeros' or a class name, got {self.online.init!r}")
        if self.env is not None:
            for side, kind in (("observation", "state"), ("action", "control")):
                for name, idx in getattr(self.env, side).items():
                    if name not in by_name:
                        raise ValueError(f"env.{side}: unknown signal {name!r}; signals are {', '.join(names)}")
                    sig = by_name[name]
                    if sig.is_image:
                        raise ValueError(
                            f"env.{side}.{name}: {name!r} is an image signal; its frames come from the observation "
                            f"key {sig.camera!r} (the signal's camera:), not from {side} indices"
                        )
                    if sig.kind != kind:
                        raise ValueError(f"env.{side}.{name}: signal {name!r} is a {sig.kind} signal, not {kind}")
                    if len(idx) != sig.dim:
                        raise ValueError(f"env.{side}.{name}: {len(idx)} indices but signal has dim {sig.dim}")
        if self.ros is not None:
            _check_ros(self.ros, self.signals)
        if self.lerobot is not None:
            _check_lerobot(self.lerobot, self.signals)
        return self

    # -- views used everywhere -------------------------------------------------------------------------
    def signal(self, name: str) -> Signal:
        """The signal called `name`; a `ConfigError` naming the known ones otherwise."""
        for s in self.signals:
            if s.name == name:
                return s
        raise ConfigError(f"unknown signal {name!r}; signals are {', '.join(s.name for s in self.signals)}")

    @property
    def states(self) -> list[Signal]:
        """State signals, image signals among them (as their latent), in config order."""
        return [s for s in self.signals if s.kind in ("state", "image")]

    @property
    def images(self) -> list[Signal]:
        """Image signals, in config order."""
        return [s for s in self.signals if s.is_image]

    @property
    def numeric_states(self) -> list[Signal]:
        """State signals that are not images: what a robot's observation vector holds, in config order."""
        return [s for s in self.signals if s.kind == "state"]

    @property
    def controls(self) -> list[Signal]:
        """Control signals, in config order."""
        return [s for s in self.signals if s.kind == "control"]

    @property
    def ordered(self) -> list[Signal]:
        """Signals in the order of x = (s, u): states first, then controls."""
        return self.states + self.controls

    @property
    def s_dim(self) -> int:
        """Dimension of s."""
        return sum(s.dim for s in self.states)

    @property
    def u_dim(self) -> int:
        """Dimension of u."""
        return sum(s.dim for s in self.controls)

    def slices(self) -> dict[str, slice]:
        """Signal name -> its slice of x = (s, u)."""
        out, i = {}, 0
        for s in self.ordered:
            out[s.name] = slice(i, i + s.dim)
            i += s.dim
        return out

    def to_yaml(self) -> str:
        """The config as YAML (every field, defaults included)."""
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


def _check_term(section: str, i: int, t: ObjectiveTerm, by_name: dict[str, Signal], mean_variance: bool) -> None:
    where = f"{section}.objective[{i}]"
    if t.signal not in by_name:
        raise ValueError(f"{where}: unknown signal {t.signal!r}; signals are {', '.join(by_name)}")
    sig = by_name[t.signal]
    if t.ref_image is not None:
        if t.term != "target" or not sig.is_image:
            raise ValueError(f"{where}: ref_image is the reference of a 'target' term on an image signal")
        if t.ref is not None:
            raise ValueError(f"{where}: give ref or ref_image, not both")
    if t.dims is not None and len(t.dims) != sig.dim:
        raise ValueError(f"{where}: dims has {len(t.dims)} weights but signal {sig.name!r} has dim {sig.dim}")
    if t.term == "variance":
        if not mean_variance:
            raise ValueError(f"{where}: a 'variance' term needs model.mean_variance: true")
        if sig.kind == "control":
            raise ValueError(f"{where}: a 'variance' term applies to a state signal, {sig.name!r} is a control")
    if t.term != "target" and t.ref is not None:
        raise ValueError(f"{where}: only 'target' terms take a ref")
    if t.term != "target" and (t.above != 1.0 or t.below != 1.0):
        raise ValueError(f"{where}: above/below weights apply to 'target' terms")
    if t.ref is not None:
        ref = t.ref
        if isinstance(ref, list) and ref and isinstance(ref[0], list):
            bad = [r for r in ref if len(r) != sig.dim]
            if bad:
                raise ValueError(f"{where}: every row of ref needs {sig.dim} values (signal {sig.name!r})")
        elif isinstance(ref, list) and len(ref) != sig.dim:
            raise ValueError(f"{where}: ref has {len(ref)} values but signal {sig.name!r} has dim {sig.dim}")


def _check_ros(ros: RosConfig, signals: list[Signal]) -> None:
    """Refuse every topic-map entry that could not work, naming it (`ros.state[1] (vel)`)."""
    from dpmpb import rosmsg

    by_name = {s.name: s for s in signals}
    seen: dict[str, str] = {}
    topic_types: dict[str, str] = {}
    for section, kind in (("state", "state"), ("command", "control")):
        for i, e in enumerate(getattr(ros, section)):
            where = f"ros.{section}[{i}] ({e.signal})"
            if e.signal not in by_name:
                raise ValueError(f"{where}: unknown signal {e.signal!r}; signals are {', '.join(by_name)}")
            sig = by_name[e.signal]
            image_signal = sig.kind == "image"
            if sig.kind != kind and not (image_signal and section == "state"):
                raise ValueError(
                    f"{where}: {e.signal!r} is a {sig.kind} signal; ros.{section} maps {kind} signals"
                    + (" (commands go under ros.command)" if section == "state" else " (sensors go under ros.state)")
                )
            if e.signal in seen:
                raise ValueError(f"{where}: signal {e.signal!r} is mapped twice (also in {seen[e.signal]})")
            seen[e.signal] = where
            msg_type = rosmsg.lookup(e.type)
            if msg_type is None:
                raise ValueError(f"{where}: unknown message type {e.type!r}; supported: {', '.join(rosmsg.TYPES)}")
            if topic_types.setdefault(e.topic, msg_type.name) != msg_type.name:
                raise ValueError(
                    f"{where}: topic {e.topic} is also mapped as {topic_types[e.topic]}; one topic has one type"
                )
            if msg_type.image is not None:
                if not image_signal:
                    raise ValueError(
                        f"{where}: {msg_type.name} carries camera frames, but {e.signal!r} is a numeric {sig.kind} "
                        f"signal (dim {sig.dim}); map it onto an image signal ({{name: z, kind: image, size: [64, 64], "
                        "latent: 16})"
                    )
                if e.field is not None or e.index is not None or e.names is not None:
                    raise ValueError(f"{where}: an image message takes no field, index or names")
                continue
            if image_signal:
                raise ValueError(
                    f"{where}: {e.signal!r} is an image signal; map it to sensor_msgs/Image or CompressedImage"
                )
            _check_fields(where, e, msg_type, sig)
    missing = [s.name for s in signals if s.name not in seen]
    if missing:
        raise ValueError(
            f"ros: no topic for signal(s) {', '.join(missing)}; every state signal needs a ros.state entry and every "
            "control signal a ros.command entry"
        )
    _check_command_topics(ros)


def _check_fields(where: str, e: RosTopic, msg_type, sig: Signal) -> None:
    from dpmpb import rosmsg

    fields = rosmsg.field_list(msg_type, e.field)
    if not fields:
        raise ValueError(f"{where}: field is empty; {msg_type.name} has {', '.join(msg_type.fields())}")
    for f in fields:
        if f not in msg_type.fields():
            close = difflib.get_close_matches(f, msg_type.fields(), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(
                f"{where}: {msg_type.name} has no field {f!r}{hint} (its fields: {', '.join(msg_type.fields())})"
            )
    if len(fields) > 1 and rosmsg.fixed_length(msg_type, fields) is None:
        raise ValueError(f"{where}: a list of fields may only hold fixed-size ones; {', '.join(fields)} has an array")
    if e.names is not None:
        if msg_type.name != "sensor_msgs/JointState":
            raise ValueError(f"{where}: names selects joints of a sensor_msgs/JointState, not of {msg_type.name}")
        if e.index is not None:
            raise ValueError(f"{where}: give index or names, not both")
        count, what = len(e.names), "names"
    elif e.index is not None:
        if len(set(e.index)) != len(e.index):
            raise ValueError(f"{where}: index {e.index} repeats a value")
        n = rosmsg.fixed_length(msg_type, fields)
        bad = [i for i in e.index if n is not None and i >= n]
        if bad:
            raise ValueError(f"{where}: index {bad[0]} is out of range: {', '.join(fields)} has {n} value(s)")
        count, what = len(e.index), "indices"
    else:
        count, what = rosmsg.fixed_length(msg_type, fields), "values"
        if count is None:  # all of an array: its length is checked when a message arrives
            return
    if count != sig.dim:
        raise ValueError(f"{where}: {count} {what} but signal {sig.name!r} has dim {sig.dim}")


def _check_command_topics(ros: RosConfig) -> None:
    """Entries that share a command topic must write disjoint parts of it."""
    from dpmpb import rosmsg

    parts: dict[tuple[str, str], list[tuple[str, list[int] | None]]] = {}
    for e in ros.command:
        msg_type = rosmsg.lookup(e.type)
        if e.names is not None:
            raise ValueError(f"ros.command ({e.signal}): names selects joints of received messages; use index")
        for f in rosmsg.field_list(msg_type, e.field):
            n = msg_type.length(f)
            idx = e.index if n is None else list(range(n)) if e.index is None else e.index
            parts.setdefault((e.topic, f), []).append((e.signal, idx))
    for (topic, f), entries in parts.items():
        if len(entries) < 2:
            continue
        if any(idx is None for _, idx in entries):
            names = ", ".join(s for s, _ in entries)
            raise ValueError(f"ros.command: {names} all write {topic} {f}; give each an index into it")
        clash = _overlap(entries)
        if clash:
            raise ValueError(f"ros.command: {clash[0]} and {clash[1]} both write {topic} {f}[{clash[2]}]")


def _overlap(entries: list[tuple[str, list[int]]]) -> tuple[str, str, int] | None:
    """(signal, the signal before it, index) of the first index two entries share, or None."""
    taken: dict[int, str] = {}
    for signal, index in entries:
        for i in index:
            if i in taken:
                return signal, taken[i], i
            taken[i] = signal
    return None


def lerobot_map(config: Config) -> dict[str, list[tuple[str, list[int]]]]:
    """Feature -> [(signal, its indices into the feature)] for the config's `lerobot` section (or its default).

    Entries without `index` take the next `dim` values after the entries before them on the same feature.
    """
    return _lerobot_parts(config.lerobot or LeRobotConfig(), config.signals)


def lerobot_images(config: Config) -> dict[str, str]:
    """Image signal -> the LeRobot feature of its frames (`lerobot.images`, or `observation.images.<camera>`)."""
    given = (config.lerobot.images if config.lerobot else None) or []
    named = {e.signal: e.feature for e in given}
    return {s.name: named.get(s.name, f"observation.images.{s.camera}") for s in config.images}


def _lerobot_parts(section: LeRobotConfig, signals: list[Signal]) -> dict[str, list[tuple[str, list[int]]]]:
    out: dict[str, list[tuple[str, list[int]]]] = {}
    for side, default_feature, kind in (("state", "observation.state", "state"), ("action", "action", "control")):
        entries = getattr(section, side)
        if entries is None:
            entries = [LeRobotFeature(signal=s.name, feature=default_feature) for s in signals if s.kind == kind]
        dims = {s.name: s.dim for s in signals}
        for e in entries:
            taken = out.setdefault(e.feature, [])
            start = max((max(idx) + 1 for _, idx in taken if idx), default=0)
            index = list(e.index) if e.index is not None else list(range(start, start + dims[e.signal]))
            taken.append((e.signal, index))
    return out


def _check_lerobot(section: LeRobotConfig, signals: list[Signal]) -> None:
    """Refuse every feature-map entry that could not work, naming it (`lerobot.state[1] (vel)`)."""
    by_name = {s.name: s for s in signals}
    seen: dict[str, str] = {}
    for side, kind in (("state", "state"), ("action", "control")):
        entries = getattr(section, side)
        if entries is None:
            seen.update({s.name: f"lerobot.{side} (default)" for s in signals if s.kind == kind})
            continue
        for i, e in enumerate(entries):
            where = f"lerobot.{side}[{i}] ({e.signal})"
            if e.signal not in by_name:
                raise ValueError(f"{where}: unknown signal {e.signal!r}; signals are {', '.join(by_name)}")
            sig = by_name[e.signal]
            if sig.kind != kind:
                hint = " (image signals go under lerobot.images)" if sig.is_image else ""
                raise ValueError(
                    f"{where}: {e.signal!r} is a {sig.kind} signal; lerobot.{side} maps {kind} signals{hint}"
                )
            if e.signal in seen:
                raise ValueError(f"{where}: signal {e.signal!r} is mapped twice (also in {seen[e.signal]})")
            seen[e.signal] = where
            if e.index is not None:
                if len(set(e.index)) != len(e.index):
                    raise ValueError(f"{where}: index {e.index} repeats a value")
                if len(e.index) != sig.dim:
                    raise ValueError(f"{where}: {len(e.index)} indices but signal {sig.name!r} has dim {sig.dim}")
        missing = [s.name for s in signals if s.kind == kind and s.name not in seen]
        if missing:
            raise ValueError(f"lerobot.{side}: no feature for {kind} signal(s) {', '.join(missing)}")
    features = set(_lerobot_parts(section, signals))
    for i, e in enumerate(section.images or []):
        where = f"lerobot.images[{i}] ({e.signal})"
        if e.signal not in by_name or not by_name[e.signal].is_image:
            images = ", ".join(s.name for s in signals if s.is_image) or "none"
            raise ValueError(f"{where}: {e.signal!r} is not an image signal (image signals: {images})")
        if e.signal in seen:
            raise ValueError(f"{where}: signal {e.signal!r} is mapped twice (also in {seen[e.signal]})")
        seen[e.signal] = where
        if e.index is not None:
            raise ValueError(f"{where}: an image feature takes no index (the whole frame is the signal's)")
        if e.feature in features:
            raise ValueError(f"{where}: feature {e.feature!r} also gives numeric signals")
        features.add(e.feature)
    for feature, parts in _lerobot_parts(section, signals).items():
        clash = _overlap(parts)
        if clash:
            raise ValueError(f"lerobot: {clash[0]} and {clash[1]} both take {feature}[{clash[2]}]")


# -- loading ---------------------------------------------------------------------------------------------
def _fields(model: type[BaseModel]) -> list[str]:
    return list(model.model_fields)


def _describe_loc(loc: tuple[Any, ...], raw: Any) -> str:
    """`signals.2.min` -> `signals[2] (tau).min`: name the signal, not only its position."""
    parts: list[str] = []
    node = raw
    for key in loc:
        if isinstance(key, int):
            label = f"[{key}]"
            if isinstance(node, list) and key < len(node):
                item = node[key]
                label_key = next((k for k in ("name", "signal") if isinstance(item, dict) and k in item), None)
                if label_key is not None and isinstance(item[label_key], str):
                    label += f" ({item[label_key]})"
                node = item
            else:
                node = None
            parts.append(label)
        else:
            if key in ("function-after", "function-before") or str(key).startswith(("list[", "dict[", "float")):
                continue
            parts.append(("." if parts else "") + str(key))
            node = node.get(key) if isinstance(node, dict) else None
    return "".join(parts)


_SECTIONS = {
    "": Config,
    "model": ModelConfig,
    "train": TrainConfig,
    "online": OnlineConfig,
    "control": ControlConfig,
    "anomaly": AnomalyConfig,
    "env": EnvConfig,
    "autoencoder": AutoencoderConfig,
    "ros": RosConfig,
    "state": RosTopic,
    "command": RosTopic,
    "signals": Signal,
    "objective": ObjectiveTerm,
}


def _suggest(loc: tuple[Any, ...]) -> str:
    key = str(loc[-1])
    parent = next((str(k) for k in reversed(loc[:-1]) if isinstance(k, str)), "")
    model = _SECTIONS.get(parent)
    if model is None:
        return ""
    close = difflib.get_close_matches(key, _fields(model), n=1)
    return f"; did you mean {close[0]!r}?" if close else f"; known keys: {', '.join(_fields(model))}"


def format_validation_error(err: ValidationError, raw: Any, source: str) -> str:
    """One line per problem: `<file>: <field>: <message>`."""
    lines = []
    for e in err.errors():
        loc = tuple(e["loc"])
        where = _describe_loc(loc, raw)
        msg = e["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if e["type"] == "extra_forbidden":
            msg = f"unknown key {loc[-1]!r}{_suggest(loc)}"
        elif e["type"] == "missing":
            msg = "required field is missing"
        elif "input" in e and e["type"] not in ("value_error", "assertion_error"):
            msg = f"{msg} (got {e['input']!r})"
        lines.append(f"{source}: {where}: {msg}" if loc else f"{source}: {msg}")
    return "\n".join(lines)


def config_from_dict(raw: Any, source: str = "<config>") -> Config:
    """Validate a parsed config; `source` names it in errors."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: the config must be a mapping with a 'signals' list, got {type(raw).__name__}")
    try:
        return Config.model_validate(raw)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, raw, source)) from None


def load_config(path: str | Path) -> Config:
    """Read and validate a YAML config; every problem is reported with the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or str(err)
        raise ConfigError(f"{path}:{where}: not valid YAML: {problem}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file; a config is YAML") from None
    return config_from_dict(raw, str(path))


def save_config(config: Config, path: str | Path) -> None:
    """Write the config as YAML (atomically)."""
    atomic_write_text(Path(path), config.to_yaml())
