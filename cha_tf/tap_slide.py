"""Sliding a CHM encoder's window by tap products: the LiteRT rollout.

A level's output at position t is ``bias + sum_j W_j x[t + j - left]`` (kernel
K, 'same' zero padding). Once an input row's products with the K taps are
known they serve every output that reads the row. When the window slides one
frame, the input rows of a level are the previous window's shifted by one
except the few near its ends whose own receptive field met the padding or the
new frame; ``TapSlider`` computes the tap products of those rows only, keeps
the products of the others by absolute row (tensors of earlier steps, never
copied into a shifted cache), and sums the outputs near the window's ends from
them (``HierarchicalConv1D.tap_sum``: one product with a 0/1 matrix each). With
kernel 5 and the 20-frame short window a slide computes the products of 1, 5
and 9 rows at H1, H2, H3 where
``HierarchicalEncoder.slide_window`` computes 6, 10 and 14 whole output
positions: for H3.6M 34 M multiply-adds per rollout step against 56 M in the
LiteRT graph (``cha_tf.complexity.forecast_macs(slide_by="tap_products")``;
speed in docs/performance.md). Same function up to float rounding.

Row bookkeeping, for a level whose input rows ``[0, A)`` and ``[T - B - 1, T)``
are new at each slide (A = B = 0 at H1: only the new frame is new; then
``A, B += left, right`` per level): the rows ``[A, T - B)`` of a window are
*stable* (their values do not depend on where the window starts); the first new
tail row becomes stable at each slide. The level recomputes its first
``A + left`` and last ``B + 1 + right`` outputs, which are the next level's new
rows. It needs ``A + B + K - 1 <= T`` (13 <= 20 for the paper's model).

The *head* of a window, its first ``a_out`` outputs (6) and the chain of head
rows below them, depends only on the window's first ``a_out + levels * right``
frames (12), which are known ``T - 12`` windows ahead (8 in the paper's model):
``precompute_heads`` computes the heads of the next 8 windows in one batched
product per level (a rollout: windows 1-8, 9-16, 17-24), and the output FC, being
linear, splits into the head's term (``head_term``, pre-activation) and the
other rows'. A slide then computes only its tail rows (1, 3, 5 at H1, H2, H3), in
``row_groups``, H3's last row with the 3 taps its outputs read; a stream keeps
the head terms of the next push's first 8 windows in its state (14 M of a
slide's 34 M multiply-adds are the head's).

The unrolled rollout holds each step's tensors in Python lists, so this form
serves ``rollout="unrolled"`` graphs (``CHA._rollout_sliding``); a streaming
state carries the stable rows of the previous window and the head terms
(``state_shapes``).
"""

from keras import ops

from cha_tf.complexity import row_groups

__all__ = ["TapSlider", "cached_heads", "concat_rows", "fits", "head_reach", "row_groups"]


def _spans(encoder):
    """Per level ``(A, B)`` and, last, the output level's: the head and tail rows
    (besides the one becoming stable) that change at each slide."""
    k = encoder.kernel_size
    left, right = (k - 1) // 2, k - 1 - (k - 1) // 2
    spans, a, b = [], 0, 0
    for _ in encoder.levels:
        spans.append((a, b))
        a, b = a + left, b + right
    return spans, (a, b)


def fits(encoder, steps):
    """Whether a window of ``steps`` frames is long enough for ``TapSlider``."""
    spans, (a, b) = _spans(encoder)
    k = encoder.kernel_size
    return all(a_ + b_ + k - 1 <= steps for a_, b_ in spans) and a + b < steps


def concat_rows(pieces, axis=1):
    """``ops.concatenate(pieces, axis)`` as a tree of concatenations of at most four
    inputs: XNNPACK runs those, where one of six fell back to LiteRT's kernel and
    split the delegated graph (one partition boundary per use). Only as many of the
    leading pieces (the kept rows, one row each) are joined first as the final
    concatenation needs: every other piece is copied once."""
    pieces = list(pieces)
    while len(pieces) > 7:  # many pieces: a balanced tree (each copied log4 times)
        pieces = [ops.concatenate(pieces[i:i + 4], axis=axis) if len(pieces[i:i + 4]) > 1
                  else pieces[i] for i in range(0, len(pieces), 4)]
    if len(pieces) > 4:  # 5-7: join the first few, so that 4 remain
        pieces = [ops.concatenate(pieces[:len(pieces) - 3], axis=axis)] + pieces[-3:]
    return ops.concatenate(pieces, axis=axis) if len(pieces) > 1 else pieces[0]


def head_reach(encoder):
    """Frames a window's head (its first ``a_out`` outputs) depends on: its first
    ``a_out + levels * right``."""
    _, (a, _) = _spans(encoder)
    k = encoder.kernel_size
    return a + len(encoder.levels) * (k - 1 - (k - 1) // 2)


def cached_heads(encoder, steps):
    """How many head terms a stream carries: the windows after the first whose
    heads read only observed frames (``steps - head_reach``; 8 for 20 frames)."""
    return max(0, steps - head_reach(encoder))


class _Rows:
    """Rows kept by absolute index: slices of the tensors that produced them."""

    def __init__(self):
        self.blocks = []  # (first row, tensor [B, n, C])

    def add(self, first, tensor):
        self.blocks.append((first, tensor))

    def get(self, start, end):
        """Rows ``[start, end)`` as a list of slices, in order (a whole tensor as
        itself: a slice of all its rows would still be an op to run)."""
        pieces, row = [], start
        while row < end:
            first, tensor = self._block(row)
            stop = min(end, first + tensor.shape[1])
            whole = row == first and stop == first + tensor.shape[1]
            pieces.append(tensor if whole else tensor[:, row - first:stop - first])
            row = stop
        return pieces

    def _block(self, row):
        held = [(f, t) for f, t in self.blocks if f <= row < f + t.shape[1]]
        if not held:
            raise ValueError(f"row {row} is not kept (rows kept: "
                             f"{[(f, f + t.shape[1]) for f, t in self.blocks]})")
        return held[0]


class TapSlider:
    """One encoder's window, slid one frame at a time by tap products.

    Args:
      encoder: a ``HierarchicalEncoder``.
      weights: ``encoder.prepare_tap_weights()``.
      steps: the window's frames (the short window, 20).

    ``start(window)`` encodes a first window; ``slide(frame)`` the next one,
    ``frame`` ``[B, 1, d]`` its new last frame; both return the encoder's
    feature ``[B, units]``. ``precompute_heads(observed)`` computes, batched,
    the head terms of the coming windows whose heads read only the first
    ``observed`` frames; ``slide`` then skips their heads. A stream resumes with
    ``resume(state)`` and saves with ``state()``: per level the stable rows' tap
    products, the last level's stable outputs, and the head terms of the next
    window's ``cached_heads`` following windows (``state_shapes``).
    """

    def __init__(self, encoder, weights, steps):
        if not fits(encoder, steps):
            raise ValueError(f"{encoder.name}: a {steps}-frame window is too short to slide "
                             "by tap products (use CHA.slide_by = 'outputs')")
        self.encoder, self.weights, self.steps = encoder, weights, int(steps)
        self.spans, self.output_span = _spans(encoder)
        k = encoder.kernel_size
        self.left, self.right = (k - 1) // 2, k - 1 - (k - 1) // 2
        self.rows = [_Rows() for _ in encoder.levels]
        self.outputs = _Rows()
        self.start_frame = 0  # absolute index of the window's first frame
        self.heads = {}  # window start -> its head term [B, units] (pre-activation)
        self.head_outputs = self.output_span[0]
        self.num_heads = cached_heads(encoder, steps)
        self.fc_kernels = self._split_fc()  # once, not in every slide
        # A window's last row is read by taps [left, K) only: where it is not the row
        # a slide keeps (b > 0), its products skip the other taps.
        self.last_taps = k - self.left
        self.last_row_weights = [level.last_taps_weights(w, self.last_taps) if b else None
                                 for level, w, (_, b) in zip(encoder.levels, weights,
                                                             self.spans)]

    @staticmethod
    def state_shapes(encoder, steps):
        """Shapes (without the batch) of ``state()``: per level
        ``[T - A - B, K * channels]``, then the outputs ``[T - A - B, channels]``."""
        spans, (a, b) = _spans(encoder)
        k = encoder.kernel_size
        shapes = [(steps - a_ - b_, k * level.num_nodes * level.filters)
                  for (a_, b_), level in zip(spans, encoder.levels)]
        last = encoder.levels[-1]
        heads = [(cached_heads(encoder, steps), encoder.units)]
        return shapes + [(steps - a - b, last.num_nodes * last.filters)] + heads

    def _split_fc(self):
        """The output FC's kernel split at the head rows: ``[a_out * C, units]`` and
        ``[(T - a_out) * C, units]``, and its bias."""
        kernel, bias = self.weights[3]  # [frames, channels, units]
        _, channels, units = kernel.shape
        a = self.head_outputs
        return (ops.reshape(kernel[:a], (a * channels, units)),
                ops.reshape(kernel[a:], ((self.steps - a) * channels, units)), bias)

    def _flat_product(self, rows, kernel):
        return ops.matmul(ops.reshape(rows, (-1, rows.shape[1] * rows.shape[2])), kernel)

    def head_term(self, head):
        """The output FC's pre-activation term of a window's head outputs
        ``[B, a_out, C]``: ``FC(flat(outputs)) = act(head_term + rest term + bias)``."""
        return self._flat_product(head, self.fc_kernels[0])

    def _feature(self, head_term, rest):
        """The encoder's feature from the head term and the other output rows."""
        _, kernel, bias = self.fc_kernels
        # The bias beside the product: LiteRT fuses the two into one FC op.
        return self.encoder.activate_feature(head_term + (self._flat_product(rest, kernel) + bias))

    def start(self, window):
        """Encode ``window`` ``[B, T, d]`` from scratch (its first frame is row 0)."""
        t = self.steps
        x = window
        for level, rows, weights, (a, b) in zip(self.encoder.levels, self.rows, self.weights,
                                                 self.spans):
            products = level.tap_products(x, weights)
            rows.add(a, products[:, a:t - b])
            x = level.tap_sum(products, weights, self.left, self.right)
        a, b = self.output_span
        self.outputs.add(a, x[:, a:t - b])
        return self._feature(self.head_term(x[:, :a]), x[:, a:])

    def resume(self, state):
        """Continue a stream: ``state`` as ``state()`` returned for the previous window."""
        levels = len(self.rows)
        for rows, kept, (a, _) in zip(self.rows, state[:levels], self.spans):
            rows.add(a - 1, kept)
        self.outputs.add(self.output_span[0] - 1, state[levels])
        heads = state[levels + 1]
        for i in range(self.num_heads):  # slice + reshape: XNNPACK runs those
            self.heads[i] = ops.reshape(heads[:, i:i + 1], (-1, heads.shape[-1]))
        self.start_frame = -1

    def state(self):
        """The current window's stable rows and the head terms of the windows after
        it, to ``resume`` the next window from (after ``precompute_heads``)."""
        t, s = self.steps, self.start_frame
        kept = [concat_rows(rows.get(s + a, s + t - b))
                for rows, (a, b) in zip(self.rows, self.spans)]
        a, b = self.output_span
        missing = [w for w in range(s + 1, s + 1 + self.num_heads) if w not in self.heads]
        if missing:
            raise ValueError(f"no head terms of windows {missing}: call precompute_heads first")
        units = self.encoder.units
        heads = concat_rows([ops.reshape(self.heads[w], (-1, 1, units))
                             for w in range(s + 1, s + 1 + self.num_heads)])
        return kept + [concat_rows(self.outputs.get(s + a, s + t - b)), heads]

    def precompute_heads(self, observed, last=None):
        """Head terms of the windows after the current one (up to window ``last``)
        whose heads read only the frames before absolute frame ``observed`` (and are
        not known yet): one batched product per level, the windows stacked on the
        batch axis. The stable rows of the current window reach the heads of the
        next ``cached_heads`` windows: ``observed`` = current start + ``steps``."""
        reach = head_reach(self.encoder)
        end = observed - reach + 1 if last is None else min(observed - reach, last) + 1
        starts = [w for w in range(self.start_frame + 1, end) if w not in self.heads]
        if not starts:
            return
        k, n = self.encoder.kernel_size, len(starts)
        head = None  # per window its head rows at the level's input, [n*B, a, C]
        for level, rows, weights, (a, _) in zip(self.encoder.levels, self.rows, self.weights,
                                                 self.spans):
            stable = concat_rows([concat_rows(rows.get(w + a, w + a + k - 1)) for w in starts],
                                 axis=0)
            block = [stable] if head is None else [level.tap_products(head, weights), stable]
            head = level.tap_sum(concat_rows(block), weights, zeros_before=self.left)
        units = self.encoder.units
        terms = ops.reshape(self.head_term(head), (n, -1, units))
        for i, w in enumerate(starts):
            self.heads[w] = ops.reshape(terms[i:i + 1], (-1, units))

    def _grouped_products(self, level, pieces, weights, last_weights=None):
        """The tap products of the rows of ``pieces`` (tensors ``[B, n_i, C]`` in row
        order), one product per ``row_groups`` group; a last group of one row takes
        ``last_weights`` (its last taps only) where given: ``(products by row, rows,
        the last row's tap count or None)``."""
        inputs, products, rows = _Rows(), _Rows(), 0
        for piece in pieces:
            inputs.add(rows, piece)
            rows += piece.shape[1]
        groups = row_groups(rows)
        last_taps = self.last_taps if last_weights is not None and groups[-1] == 1 else None
        start = 0
        for i, size in enumerate(groups):
            group = concat_rows(inputs.get(start, start + size))
            short = last_taps is not None and i == len(groups) - 1
            products.add(start, level.tap_products(group, last_weights if short else weights))
            start += size
        return products, rows, last_taps

    def slide(self, frame):
        """Slide the window one frame on, ``frame`` ``[B, 1, d]`` its new last frame;
        a head term of ``precompute_heads`` (or the stream state) skips the head."""
        self.start_frame += 1
        s, t, k = self.start_frame, self.steps, self.encoder.kernel_size
        known = self.heads.get(s)
        head, tail = None, frame  # the new rows of H1: none at the head, the new frame
        for level, rows, weights, last_weights, (a, b) in zip(
                self.encoder.levels, self.rows, self.weights, self.last_row_weights,
                self.spans):
            new = [tail] if head is None or known is not None else [head, tail]
            products, n, last_taps = self._grouped_products(level, new, weights, last_weights)
            rows.add(s + t - b - 1, products.get(n - b - 1, n - b)[0])
            # Outputs [0, a + left) read rows [-left, a + k - 1); [t - b - 1 - right, t)
            # read rows [t - b - k, t + right). Rows outside the window are zeros.
            if known is None:
                head_rows = products.get(0, n - b - 1) + rows.get(s + a, s + a + k - 1)
                head = level.tap_sum(concat_rows(head_rows), weights, zeros_before=self.left)
            tail_rows = rows.get(s + t - b - k, s + t - b - 1) + products.get(n - b - 1, n)
            if last_taps is None:
                tail = level.tap_sum(concat_rows(tail_rows), weights, zeros_after=self.right)
            else:
                channels = level.num_nodes * level.filters
                block = concat_rows([ops.reshape(p, (-1, p.shape[1] * p.shape[2] // channels,
                                                     channels)) for p in tail_rows])
                tail = level.tap_sum(block, weights, zeros_after=self.right,
                                     last_taps=last_taps)
        a, b = self.output_span
        self.outputs.add(s + t - b - 1, tail[:, :1])
        rest = concat_rows(self.outputs.get(s + a, s + t - b - 1) + [tail])
        return self._feature(self.head_term(head) if known is None else known, rest)
