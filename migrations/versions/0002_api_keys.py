"""API keys, and the owner of every case and run.

``api_keys`` stores only a SHA-256 hash of each key.  ``cases.owner_id``/``runs.owner_id`` name the
key that made a row (NULL: made while authentication was off).  The Idempotency-Key becomes unique
per owner: ``runs.idempotency_scope`` is the owner id, or '' for rows made without a key, because a
NULL would be distinct from every other NULL in a UNIQUE constraint on both SQLite and PostgreSQL
and so would stop guarding the keyless case.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14 17:35:00
"""
from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = '0002'
down_revision: str | None = '0001'
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table('api_keys',
    sa.Column('id', sa.String(length=36), nullable=False),
    sa.Column('name', sa.String(length=200), nullable=False),
    sa.Column('key_hash', sa.String(length=64), nullable=False),
    sa.Column('is_admin', sa.Boolean(), nullable=False),
    sa.Column('created_at', sa.DateTime(timezone=True), nullable=False),
    sa.Column('revoked_at', sa.DateTime(timezone=True), nullable=True),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_api_keys')),
    sa.UniqueConstraint('key_hash', name=op.f('uq_api_keys_key_hash'))
    )
    with op.batch_alter_table('cases', schema=None) as batch_op:
        batch_op.add_column(sa.Column('owner_id', sa.String(length=36), nullable=True))
        batch_op.create_index(batch_op.f('ix_cases_owner_id'), ['owner_id'], unique=False)
        batch_op.create_foreign_key(batch_op.f('fk_cases_owner_id_api_keys'), 'api_keys', ['owner_id'], ['id'])

    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('owner_id', sa.String(length=36), nullable=True))
        batch_op.add_column(sa.Column('idempotency_scope', sa.String(length=36), server_default='',
                                      nullable=False))
        batch_op.drop_constraint('uq_runs_idempotency_key', type_='unique')
        batch_op.create_unique_constraint(batch_op.f('uq_runs_idempotency_scope'),
                                          ['idempotency_scope', 'idempotency_key'])
        batch_op.create_index(batch_op.f('ix_runs_owner_id'), ['owner_id'], unique=False)
        batch_op.create_foreign_key(batch_op.f('fk_runs_owner_id_api_keys'), 'api_keys', ['owner_id'], ['id'])


def downgrade() -> None:
    with op.batch_alter_table('runs', schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f('fk_runs_owner_id_api_keys'), type_='foreignkey')
        batch_op.drop_index(batch_op.f('ix_runs_owner_id'))
        batch_op.drop_constraint(batch_op.f('uq_runs_idempotency_scope'), type_='unique')
        batch_op.create_unique_constraint('uq_runs_idempotency_key', ['idempotency_key'])
        batch_op.drop_column('idempotency_scope')
        batch_op.drop_column('owner_id')

    with op.batch_alter_table('cases', schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f('fk_cases_owner_id_api_keys'), type_='foreignkey')
        batch_op.drop_index(batch_op.f('ix_cases_owner_id'))
        batch_op.drop_column('owner_id')

    op.drop_table('api_keys')
