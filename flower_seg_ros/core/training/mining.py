"""Hard-negative mining over the flowerless real tiles.

Between fine-tuning phases :class:`HardNegativeMiner` scores every training tile with the
current network and draws the negative slots half uniformly, half in proportion to each tile's
false-positive fraction (``hard``): tiles where the network still sees flowers (soil and
stones, sky gaps, nets, posts) come back to the batches more often, without the easy ones
being forgotten or a few pale tiles (which may resemble dense bloom) taking over. Each round's mean
false-positive fraction is kept in ``history``, so the report shows it falling phase by phase.
"""

from flower_seg_ros.core.training.evaluation import negative_scores
import numpy as np


class HardNegativeMiner:
    """Sampling weights over a :class:`NegativeBank`, renewed by :meth:`mine`."""

    def __init__(self, bank, threshold=0.3, hard=0.5, scale=0.5):
        if not len(bank):
            raise ValueError('bank: no negative images to mine')
        if not 0.0 < threshold < 1.0:
            raise ValueError(f'threshold: must lie in (0, 1), got {threshold}')
        if not 0.0 <= hard <= 1.0:
            raise ValueError(f'hard: must lie in [0, 1], got {hard}')
        self.bank = bank
        self.threshold = float(threshold)
        self.hard = float(hard)
        self.scale = float(scale)
        self.weights = np.full(len(bank), 1.0 / len(bank))
        self.history = []

    def mine(self, model, step):
        """Score all tiles with ``model``, renew the weights, record and return the round."""
        result = negative_scores(model, self.bank, self.scale, self.threshold)
        fp = result['fp_fraction']
        uniform = np.full(len(fp), 1.0 / len(fp))
        self.weights = uniform if fp.sum() <= 0 else (
            (1.0 - self.hard) * uniform + self.hard * fp / fp.sum())
        top = np.argsort(fp)[::-1][:5]
        record = {'step': int(step), 'fp_fraction': float(fp.mean()),
                  'tiles_with_fp': int(np.count_nonzero(fp > 0)),
                  'by_source': result['by_source'],
                  'hardest': [(self.bank.paths[i], float(fp[i])) for i in top],
                  'hard_share': float(self.weights[fp > fp.mean()].sum())}
        self.history.append(record)
        return record

    def state(self):
        """Weights and history, for a checkpoint."""
        return {'weights': self.weights.tolist(), 'history': self.history}

    def load_state(self, state):
        """Restore :meth:`state` (a resumed run samples as the interrupted one would have)."""
        weights = np.asarray(state['weights'], np.float64)
        if weights.shape != self.weights.shape:
            raise ValueError(f'miner state: {weights.size} weights for {len(self.bank)} tiles')
        self.weights = weights
        self.history = list(state['history'])

    def sample(self, rng):
        """Index of a tile drawn by the current weights."""
        return int(rng.choice(len(self.weights), p=self.weights))
