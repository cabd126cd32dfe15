method: bt
order: 5
orders: []
